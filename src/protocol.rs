//! protocol: the JSON-lines edge of the env stage, so any language (Python, MATLAB, a test
//! harness) can drive the environment through `pickplace env`. It depends on `env` only.
//!
//! Every request is one line of JSON and gets one line back; a bad line gets
//! `{"error":"..."}` and the stream goes on. Actions and positions use the lesson's 1-based
//! numbering. Rewards are written as the shortest decimal that round-trips the f64.

use std::io::{self, BufRead, Write};

use serde::Serialize;
use serde_json::{Map, Value};

use crate::env::pick_place::{self, Task};
use crate::env::{Env, PickPlace, RewardKind, TimeLimit};

#[derive(Serialize)]
struct TransitionReply {
    next_state: Vec<i64>,
    reward: f64,
    done: bool,
}

#[derive(Serialize)]
struct StepReply {
    state: Vec<i64>,
    reward: f64,
    terminated: bool,
    truncated: bool,
}

#[derive(Serialize)]
struct ErrorReply<'a> {
    error: &'a str,
}

/// Answers one stateless `pickplace env transition` line:
/// `{"n":N,"m":M,"state":[...],"action":A}` → `{"next_state":[...],"reward":R,"done":B}`.
pub fn transition_line(line: &str, reward: RewardKind) -> String {
    reply(transition(line, reward))
}

fn transition(line: &str, reward: RewardKind) -> Result<String, String> {
    let obj = parse_object(line)?;
    let task =
        Task::from_i64(int_field(&obj, "n")?, int_field(&obj, "m")?).map_err(|e| e.to_string())?;
    let state = task
        .state_from_slice(&int_array(&obj, "state")?)
        .map_err(|e| e.to_string())?;
    let action = task
        .action(int_field(&obj, "action")?)
        .map_err(|e| e.to_string())?;
    let next = pick_place::transition(&state, action);
    to_line(&TransitionReply {
        next_state: task.state_vec(&next),
        reward: reward.reward(&state, action, &next),
        done: pick_place::is_done(&next),
    })
}

/// One `pickplace env serve` session: an environment with a time limit, driven by
/// `{"cmd":"reset","seed":S}` (seed optional), `{"cmd":"step","action":A}`,
/// `{"cmd":"valid_actions"}` and `{"cmd":"render"}`.
pub struct Session {
    env: TimeLimit<PickPlace>,
    started: bool,
}

impl Session {
    /// A session on `task`; episodes are truncated after `max_steps` steps when given.
    pub fn new(task: Task, reward: RewardKind, max_steps: Option<u32>) -> Self {
        let env = PickPlace::new(task, reward, Default::default());
        Session {
            env: TimeLimit::new(env, max_steps.unwrap_or(u32::MAX)),
            started: false,
        }
    }

    /// Answers one request line.
    pub fn handle(&mut self, line: &str) -> String {
        reply(self.command(line))
    }

    fn command(&mut self, line: &str) -> Result<String, String> {
        let obj = parse_object(line)?;
        let task = self.env.env.task;
        let cmd = match obj.get("cmd") {
            Some(Value::String(cmd)) => cmd.as_str(),
            Some(other) => return Err(format!("field \"cmd\" must be a string, got {other}")),
            None => return Err(format!("missing field \"cmd\": expected one of {COMMANDS}")),
        };
        if cmd != "reset" && !self.started {
            return Err(format!(
                "no episode yet: send {{\"cmd\":\"reset\"}} before {cmd:?}"
            ));
        }
        match cmd {
            "reset" => {
                let seed = match obj.get("seed") {
                    None | Some(Value::Null) => None,
                    // Any u64, or an integral float within i64 (as `as_int` reads it).
                    Some(v) => Some(
                        v.as_u64()
                            .or_else(|| as_int(v).and_then(|i| u64::try_from(i).ok()))
                            .ok_or_else(|| {
                                format!("field \"seed\" must be a non-negative integer, got {v}")
                            })?,
                    ),
                };
                let state = self.env.reset(seed);
                self.started = true;
                to_line(&serde_json::json!({ "state": task.state_vec(&state) }))
            }
            "step" => {
                let action = task
                    .action(int_field(&obj, "action")?)
                    .map_err(|e| e.to_string())?;
                let step = self.env.step(action.index());
                to_line(&StepReply {
                    state: task.state_vec(&step.state),
                    reward: step.reward,
                    terminated: step.terminated,
                    truncated: step.truncated,
                })
            }
            "valid_actions" => to_line(&serde_json::json!({
                "valid_actions": task.valid_action_numbers(&self.env.state())
            })),
            "render" => to_line(&serde_json::json!({ "render": task.render(&self.env.state()) })),
            other => Err(format!("unknown cmd {other:?}: expected one of {COMMANDS}")),
        }
    }
}

const COMMANDS: &str = "\"reset\", \"step\", \"valid_actions\", \"render\"";

/// Reads request lines from `input` until it ends, writing one answer line per request to
/// `output`. Blank lines are skipped. Output is flushed whenever no further input is buffered,
/// so an interactive driver gets each answer at once and a piped batch is not slowed down.
pub fn serve_lines<R: BufRead, W: Write>(
    mut input: R,
    output: &mut W,
    mut answer: impl FnMut(&str) -> String,
) -> io::Result<()> {
    let mut raw = Vec::new();
    loop {
        raw.clear();
        if input.read_until(b'\n', &mut raw)? == 0 {
            return output.flush();
        }
        let reply = match std::str::from_utf8(&raw) {
            Ok(line) if line.trim().is_empty() => None,
            Ok(line) => Some(answer(line)),
            Err(e) => Some(reply(Err(format!("line is not valid UTF-8: {e}")))),
        };
        if let Some(reply) = reply {
            output.write_all(reply.as_bytes())?;
            output.write_all(b"\n")?;
        }
        if input.fill_buf()?.is_empty() {
            output.flush()?;
        }
    }
}

fn reply(result: Result<String, String>) -> String {
    result.unwrap_or_else(|error| {
        serde_json::to_string(&ErrorReply { error: &error }).expect("a string serialises")
    })
}

fn to_line<T: Serialize>(value: &T) -> Result<String, String> {
    serde_json::to_string(value).map_err(|e| format!("cannot write the answer: {e}"))
}

fn parse_object(line: &str) -> Result<Map<String, Value>, String> {
    match serde_json::from_str::<Value>(line) {
        Ok(Value::Object(obj)) => Ok(obj),
        Ok(other) => Err(format!("expected a JSON object, got {other}")),
        Err(e) => Err(format!("invalid JSON ({e}): {}", line.trim_end())),
    }
}

/// An integer, also when written as an integral float (MATLAB's `jsonencode` of a double).
fn as_int(v: &Value) -> Option<i64> {
    v.as_i64().or_else(|| {
        v.as_f64()
            .filter(|x| x.fract() == 0.0 && x.abs() < 9.0e15)
            .map(|x| x as i64)
    })
}

fn int_field(obj: &Map<String, Value>, name: &str) -> Result<i64, String> {
    let v = obj
        .get(name)
        .ok_or_else(|| format!("missing field {name:?}"))?;
    as_int(v).ok_or_else(|| format!("field {name:?} must be an integer, got {v}"))
}

fn int_array(obj: &Map<String, Value>, name: &str) -> Result<Vec<i64>, String> {
    let v = obj
        .get(name)
        .ok_or_else(|| format!("missing field {name:?}"))?;
    let items = v
        .as_array()
        .ok_or_else(|| format!("field {name:?} must be an array of integers, got {v}"))?;
    items
        .iter()
        .enumerate()
        .map(|(i, x)| {
            as_int(x).ok_or_else(|| format!("{name}({}) must be an integer, got {x}", i + 1))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transition_answers_with_the_lesson_numbers() {
        let line = r#"{"n":1,"m":3,"state":[1,0,2,3],"action":3}"#;
        assert_eq!(
            transition_line(line, RewardKind::Shaped),
            r#"{"next_state":[1,0,2,3],"reward":-2.01,"done":false}"#
        );
        let line = r#"{"n":1,"m":3,"state":[3,1,0,3],"action":2,"extra":"ignored"}"#;
        assert_eq!(
            transition_line(line, RewardKind::Shaped),
            r#"{"next_state":[3,0,3,3],"reward":2.0,"done":true}"#
        );
        let line = r#"{"n":1.0,"m":3,"state":[1.0,0,2,3],"action":1}"#;
        assert_eq!(
            transition_line(line, RewardKind::Sparse),
            r#"{"next_state":[1,0,2,3],"reward":-0.02,"done":false}"#
        );
    }

    #[test]
    fn bad_transition_lines_name_the_value() {
        let t = |line: &str| transition_line(line, RewardKind::Shaped);
        assert!(t("not json").starts_with(r#"{"error":"invalid JSON"#));
        assert!(t("[1,2]").contains("expected a JSON object"));
        assert!(t(r#"{"n":1,"m":3,"state":[1,0,2,3]}"#).contains("missing field \\\"action\\\""));
        assert!(
            t(r#"{"n":1,"m":3,"state":[1,0,2,3],"action":6}"#).contains("action 6 is out of range")
        );
        assert!(t(r#"{"n":1,"m":3,"state":[1,0,2,3],"action":2.5}"#).contains("got 2.5"));
        assert!(
            t(r#"{"n":1,"m":3,"state":[1,0,"x",3],"action":1}"#)
                .contains("state(3) must be an integer")
        );
        assert!(t(r#"{"n":2,"m":2,"state":[1,0,2,3],"action":1}"#).contains("got 2"));
    }

    #[test]
    fn a_session_resets_steps_and_truncates() {
        let task = Task::new(1, 3).unwrap();
        let mut s = Session::new(task, RewardKind::Shaped, Some(2));
        assert!(
            s.handle(r#"{"cmd":"step","action":1}"#)
                .contains("no episode yet")
        );
        let start = s.handle(r#"{"cmd":"reset","seed":7}"#);
        assert_eq!(start, s.handle(r#"{"cmd":"reset","seed":7}"#));
        let first = s.handle(r#"{"cmd":"step","action":3}"#);
        assert!(first.contains(r#""truncated":false"#), "{first}");
        let second = s.handle(r#"{"cmd":"step","action":3}"#);
        assert!(
            second.contains(r#""terminated":false,"truncated":true"#),
            "{second}"
        );
        let valid = s.handle(r#"{"cmd":"valid_actions"}"#);
        assert!(
            valid.starts_with(r#"{"valid_actions":["#) && valid.ends_with("4,5]}"),
            "{valid}"
        );
        assert!(
            s.handle(r#"{"cmd":"render"}"#)
                .contains("Arm at Location 1")
        );
        assert!(s.handle(r#"{"cmd":"fly"}"#).contains("unknown cmd"));
        assert!(
            !s.handle(r#"{"cmd":"reset","seed":18446744073709551615}"#)
                .contains("error")
        );
        assert!(
            s.handle(r#"{"cmd":"reset","seed":-1}"#)
                .contains("non-negative")
        );
    }

    #[test]
    fn serve_lines_answers_each_line_and_skips_blank_ones() {
        let input = b"{\"n\":1,\"m\":3,\"state\":[2,0,2,3],\"action\":1}\n\n\xff\n";
        let mut out = Vec::new();
        serve_lines(&input[..], &mut out, |l| {
            transition_line(l, RewardKind::Shaped)
        })
        .unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(
            lines[0],
            r#"{"next_state":[2,1,0,3],"reward":-1.0,"done":false}"#
        );
        assert!(lines[1].contains("not valid UTF-8"));
    }
}
