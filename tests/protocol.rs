//! Integration tests of the `pickplace` binary's edges: the JSON-lines env protocol, `sim`, and
//! bad input (exit code 2, a message naming the value, never a panic).

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, Command, Output, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::thread;
use std::time::Duration;

/// How long a lockstep client waits for one answer before calling it a hang.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

/// A driver that writes one line and waits for its answer before writing the next, as a Python
/// or MATLAB loop does. Answers are read on a thread, so a missing one is a timeout, not a hang.
struct Lockstep {
    child: Child,
    stdin: Option<ChildStdin>,
    answers: Receiver<String>,
}

impl Lockstep {
    fn spawn(args: &[&str]) -> Lockstep {
        let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the binary starts");
        let stdout = BufReader::new(child.stdout.take().unwrap());
        let (send, answers) = mpsc::channel();
        thread::spawn(move || {
            for line in stdout.lines() {
                if send.send(line.expect("answers are UTF-8")).is_err() {
                    break;
                }
            }
        });
        Lockstep {
            stdin: child.stdin.take(),
            child,
            answers,
        }
    }

    /// Writes `bytes` as they are (no newline added) and flushes them to the process.
    fn write(&mut self, bytes: &[u8]) {
        let stdin = self.stdin.as_mut().unwrap();
        stdin.write_all(bytes).unwrap();
        stdin.flush().unwrap();
    }

    fn answer(&self, after: &str) -> String {
        self.answers
            .recv_timeout(ANSWER_TIMEOUT)
            .unwrap_or_else(|e| {
                let after: String = after.chars().take(80).collect();
                panic!("no answer within {ANSWER_TIMEOUT:?} after {after:?}: {e}")
            })
    }

    fn ask(&mut self, line: &str) -> String {
        self.write(format!("{line}\n").as_bytes());
        self.answer(line)
    }

    /// Closes stdin and checks the process ends cleanly with no answer left over.
    fn finish(mut self) {
        drop(self.stdin.take());
        let status = self.child.wait().unwrap();
        assert!(status.success(), "{status}");
        assert!(
            self.answers.recv_timeout(ANSWER_TIMEOUT).is_err(),
            "an extra answer"
        );
    }
}

impl Drop for Lockstep {
    fn drop(&mut self) {
        // A failed test must not leave the process behind.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn pickplace(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn lines(out: &Output) -> Vec<String> {
    String::from_utf8(out.stdout.clone())
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

#[test]
fn transition_answers_every_line_and_survives_bad_ones() {
    let input = [
        // Valid pick of a misplaced object: 0 + 1 − 2 (now carried) = −1.
        r#"{"n":1,"m":3,"state":[2,0,2,3],"action":1}"#,
        "this is not json",
        // Place on the target: done, exactly 2.
        r#"{"n":1,"m":3,"state":[3,1,0,3],"action":2}"#,
        r#"{"n":2,"m":6,"state":[1,0,2,2,5,6],"action":3}"#,
        r#"{"n":2,"m":6,"state":[1,0,2,3,5,6],"action":9}"#,
        // Two objects, move to an empty location: ((0 − 0.01) − 2) − 2.
        r#"{"n":2,"m":6,"state":[1,0,2,3,5,6],"action":6}"#,
    ]
    .join("\n");
    let out = pickplace(&["env", "transition"], &input);
    assert!(out.status.success(), "{out:?}");
    let got = lines(&out);
    assert_eq!(got.len(), 6, "{got:?}");
    assert_eq!(
        got[0],
        r#"{"next_state":[2,1,0,3],"reward":-1.0,"done":false}"#
    );
    assert!(
        got[1].starts_with(r#"{"error":"invalid JSON"#),
        "{}",
        got[1]
    );
    assert_eq!(
        got[2],
        r#"{"next_state":[3,0,3,3],"reward":2.0,"done":true}"#
    );
    assert!(
        got[3].contains("objects 1 and 2 both lie at location 2"),
        "{}",
        got[3]
    );
    assert!(
        got[4].contains("action 9 is out of range: expected 1..=8"),
        "{}",
        got[4]
    );
    let v: serde_json::Value = serde_json::from_str(&got[5]).unwrap();
    assert_eq!(v["reward"].as_f64().unwrap(), (-0.01 - 2.0) - 2.0);
}

#[test]
fn transition_sparse_reward() {
    let out = pickplace(
        &["env", "transition", "--reward", "sparse"],
        r#"{"n":1,"m":3,"state":[1,0,2,3],"action":3}"#,
    );
    assert_eq!(
        lines(&out),
        [r#"{"next_state":[1,0,2,3],"reward":-0.02,"done":false}"#]
    );
}

#[test]
fn serve_session_follows_gymnasium_rules() {
    let input = [
        r#"{"cmd":"step","action":3}"#,
        r#"{"cmd":"reset","seed":101}"#,
        r#"{"cmd":"valid_actions"}"#,
        r#"{"cmd":"step","action":0}"#,
        r#"{"cmd":"step","action":3}"#,
        r#"{"cmd":"step","action":3}"#,
        r#"{"cmd":"render"}"#,
        r#"{"cmd":"reset","seed":101}"#,
        r#"{"cmd":"jump"}"#,
    ]
    .join("\n");
    let out = pickplace(
        &[
            "env",
            "serve",
            "--objects",
            "2",
            "--locations",
            "6",
            "--max-steps",
            "2",
        ],
        &input,
    );
    assert!(out.status.success(), "{out:?}");
    let got = lines(&out);
    assert_eq!(got.len(), 9, "{got:?}");
    assert!(got[0].contains("no episode yet"), "{}", got[0]);
    let start: serde_json::Value = serde_json::from_str(&got[1]).unwrap();
    assert_eq!(start["state"].as_array().unwrap().len(), 6);
    assert_eq!(got[7], got[1], "the same seed gives the same start");
    let valid: serde_json::Value = serde_json::from_str(&got[2]).unwrap();
    let valid: Vec<u64> = valid["valid_actions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    // The arm starts empty and never on an object: no pick, no place, every move but the one
    // to the arm's own location (it would change nothing).
    let arm = start["state"][0].as_u64().unwrap();
    let moves: Vec<u64> = (3..=8).filter(|&a| a != arm + 2).collect();
    assert_eq!(valid, moves);
    assert!(got[3].contains("action 0 is out of range"), "{}", got[3]);
    assert!(
        got[4].contains(r#""terminated":false,"truncated":false"#),
        "{}",
        got[4]
    );
    assert!(
        got[5].contains(r#""terminated":false,"truncated":true"#),
        "{}",
        got[5]
    );
    assert!(got[6].contains("Arm at Location 1"), "{}", got[6]);
    assert!(got[8].contains("unknown cmd \\\"jump\\\""), "{}", got[8]);
}

#[test]
fn serve_reset_matches_sim_start_for_the_same_seed() {
    let out = pickplace(
        &["env", "serve", "--objects", "2", "--locations", "6"],
        "{\"cmd\":\"reset\",\"seed\":7}\n{\"cmd\":\"render\"}\n",
    );
    let render: serde_json::Value = serde_json::from_str(&lines(&out)[1]).unwrap();
    let frame = render["render"].as_str().unwrap();
    let sim = pickplace(
        &[
            "sim",
            "--objects",
            "2",
            "--locations",
            "6",
            "--seed",
            "7",
            "--episodes",
            "1",
        ],
        "",
    );
    assert!(sim.status.success());
    let text = String::from_utf8(sim.stdout).unwrap();
    assert!(
        text.contains(frame),
        "sim start:\n{text}\nserve start:\n{frame}"
    );
}

#[test]
fn sim_prints_frames_rewards_and_a_summary() {
    let out = pickplace(
        &[
            "sim",
            "--objects",
            "1",
            "--locations",
            "3",
            "--episodes",
            "3",
            "--valid-only",
        ],
        "",
    );
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("== Episode 3/3 (reset seed 2) =="), "{text}");
    assert!(text.contains("step 1: action "), "{text}");
    assert!(text.contains("| reward "), "{text}");
    assert!(text.contains("Arm at Location"), "{text}");
    assert!(
        text.lines().last().unwrap().starts_with("3 episode(s): "),
        "{text}"
    );
}

#[test]
fn bad_flags_exit_2_with_a_message_naming_the_value() {
    for (args, needle) in [
        (
            &["sim", "--objects", "2", "--locations", "2"][..],
            "number of locations must be between 3",
        ),
        (&["sim", "--objects", "0"][..], "got 0"),
        (&["sim", "--max-steps", "0"][..], "0"),
        (
            &["env", "transition", "--reward", "dense"][..],
            "invalid value 'dense' for '--reward <REWARD>'\n  [possible values: shaped, sparse]",
        ),
        (
            &["env", "serve", "--objects", "9", "--locations", "20"][..],
            "number of objects must be between 1 and 8, got 9",
        ),
        (&["fly"][..], "unrecognized subcommand"),
    ] {
        let out = pickplace(args, "");
        let stderr = String::from_utf8(out.stderr).unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

#[test]
fn serve_answers_a_lockstep_driver_line_by_line() {
    let mut env = Lockstep::spawn(&["env", "serve", "--objects", "1", "--locations", "3"]);
    let start: serde_json::Value =
        serde_json::from_str(&env.ask(r#"{"cmd":"reset","seed":1}"#)).unwrap();
    let arm = start["state"][0].as_u64().unwrap();
    let valid = env.ask(r#"{"cmd":"valid_actions"}"#);
    assert!(valid.starts_with(r#"{"valid_actions":["#), "{valid}");
    // A move to another location: the arm goes there (lesson: arm_pos = a − 2).
    let to = if arm == 1 { 2 } else { 1 };
    let step: serde_json::Value =
        serde_json::from_str(&env.ask(&format!(r#"{{"cmd":"step","action":{}}}"#, to + 2)))
            .unwrap();
    assert_eq!(step["state"][0].as_u64(), Some(to), "{step}");
    assert!(env.ask(r#"{"cmd":"render"}"#).contains("Arm at Location"));
    assert!(env.ask(r#"{"cmd":"fly"}"#).contains("unknown cmd"));
    assert!(env.ask("not json").contains("invalid JSON"));
    env.finish();
}

#[test]
fn transition_answers_a_lockstep_driver_line_by_line() {
    let mut env = Lockstep::spawn(&["env", "transition"]);
    for _ in 0..3 {
        // Pick a misplaced object: 0 + 1 − 2 = −1 (see transition_answers_every_line...).
        assert_eq!(
            env.ask(r#"{"n":1,"m":3,"state":[2,0,2,3],"action":1}"#),
            r#"{"next_state":[2,1,0,3],"reward":-1.0,"done":false}"#
        );
        assert!(env.ask(r#"{"n":1,"m":3}"#).contains("missing field"));
    }
    env.finish();
}

#[test]
fn an_answer_is_not_held_back_by_the_start_of_the_next_line() {
    // A pipelining driver may send the start of its next request before reading the answer.
    let mut env = Lockstep::spawn(&["env", "transition"]);
    let line = r#"{"n":1,"m":3,"state":[2,0,2,3],"action":1}"#;
    env.write(format!("{line}\n{{\"n\":1,").as_bytes());
    assert!(env.answer(line).starts_with(r#"{"next_state":[2,1,0,3]"#));
    env.write(br#""m":3,"state":[3,1,0,3],"action":2}"#);
    env.write(b"\n");
    // Place on the target: done, exactly 2.
    assert_eq!(
        env.answer("the second half"),
        r#"{"next_state":[3,0,3,3],"reward":2.0,"done":true}"#
    );
    env.finish();
}

#[test]
fn an_overlong_line_gets_one_error_and_the_stream_goes_on() {
    let mut env = Lockstep::spawn(&["env", "transition"]);
    // 3 MiB of a valid-looking object: over the 1 MiB bound.
    let long = format!(r#"{{"n":1,"pad":"{}"}}"#, "x".repeat(3 << 20));
    let got = env.ask(&long);
    assert!(got.contains("longer than 1048576 bytes"), "{got}");
    assert_eq!(
        env.ask(r#"{"n":1,"m":3,"state":[2,0,2,3],"action":1}"#),
        r#"{"next_state":[2,1,0,3],"reward":-1.0,"done":false}"#
    );
    env.finish();
}

#[test]
fn odd_bytes_get_one_answer_each_and_no_crash() {
    let mut env = Lockstep::spawn(&["env", "serve", "--objects", "1", "--locations", "3"]);
    // JSON whitespace only: skipped, so the next answer is the reset's.
    env.write(b" \t\r\n\n");
    for bad in [
        &b"\xc2\xa0"[..],
        b"\xe2\x80\x8b",
        b"\xff\xfe",
        b"\x00",
        b"{\"cmd\":\"reset\"\xff}",
    ] {
        env.write(bad);
        env.write(b"\n");
        let got = env.answer("an odd line");
        assert!(got.starts_with(r#"{"error":"#), "{bad:?}: {got}");
    }
    assert!(
        env.ask(r#"{"cmd":"reset","seed":3.0}"#)
            .starts_with(r#"{"state":["#)
    );
    env.finish();
}
