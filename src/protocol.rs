//! protocol: the JSON-lines edge of the env stage, so any language (Python, MATLAB, a test
//! harness) can drive the environment through `pickplace env`. It depends on `env` only.
//!
//! Every request is one line of JSON and gets exactly one line back, written out as soon as the
//! line is read, so a lockstep driver (write a line, wait for the answer) never waits on a
//! buffer. A bad line gets `{"error":"..."}` and the stream goes on. Lines of JSON whitespace
//! only are skipped; a line longer than [`MAX_LINE_BYTES`] gets an error and is skipped without
//! being held in memory. Integer fields are read exactly from the number's text: `3`, or `3.0`
//! as MATLAB's `jsonencode` may write it, but never `0.9999999999999999` or `1e400`. Actions and
//! positions use the lesson's 1-based numbering. Rewards are written as the shortest decimal
//! that round-trips the f64.

use std::io::{self, BufRead, BufReader, Read, Write};

use serde::de::IgnoredAny;
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::error::Category;
use serde_json::value::RawValue;

use crate::env::pick_place::{self, State, Task};
use crate::env::{Env, Noise, PickPlace, RewardKind, TimeLimit, noise};

/// Longest request line accepted, in bytes, not counting its newline (1 MiB).
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// Largest magnitude of an integer written with a fraction or an exponent (`3.0`, `1e3`):
/// 2^53, up to which every integer is exactly a double, so the text and the sender's double
/// agree. Plain integer literals (`18446744073709551615`) are read in full.
pub const MAX_FLOAT_INTEGER: u64 = 1 << 53;

/// How many characters of a bad value or line an error message quotes.
const QUOTE_CHARS: usize = 80;

/// Size of the input buffer: a piped batch is read in chunks of this many bytes.
const READ_BUFFER: usize = 64 * 1024;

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

/// The fields of a `transition` request, each as its JSON text; other fields are ignored.
#[derive(Deserialize)]
struct TransitionRequest<'a> {
    #[serde(borrow, default, deserialize_with = "present")]
    n: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    m: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    state: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    action: Option<&'a RawValue>,
}

/// The fields of a `serve` request, each as its JSON text; other fields are ignored.
#[derive(Deserialize)]
struct SessionRequest<'a> {
    #[serde(borrow, default, deserialize_with = "present")]
    cmd: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    seed: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    action: Option<&'a RawValue>,
    #[serde(borrow, default, deserialize_with = "present")]
    state: Option<&'a RawValue>,
}

/// One outcome of an `outcomes` request.
#[derive(Serialize)]
struct OutcomeReply {
    state: Vec<i64>,
    probability: f64,
    reward: f64,
    terminated: bool,
}

/// The answer to an `outcomes` request.
#[derive(Serialize)]
struct OutcomesReply {
    outcomes: Vec<OutcomeReply>,
}

/// The answer to an `observations` request.
#[derive(Serialize)]
struct ObservationsReply {
    observations: Vec<ObservationReply>,
}

/// One observation of an `observations` request.
#[derive(Serialize)]
struct ObservationReply {
    state: Vec<i64>,
    probability: f64,
}

/// Most observations an `observations` request enumerates ((M − N + 1)^N bounds their count).
pub const MAX_OBSERVATIONS: u64 = 100_000;

/// A field that is there, even as `null` (absent fields get `None` from `default`).
fn present<'de, D: Deserializer<'de>>(d: D) -> Result<Option<&'de RawValue>, D::Error> {
    <&RawValue>::deserialize(d).map(Some)
}

/// Answers one stateless `pickplace env transition` line:
/// `{"n":N,"m":M,"state":[...],"action":A}` → `{"next_state":[...],"reward":R,"done":B}`.
pub fn transition_line(line: &str, reward: RewardKind) -> String {
    reply(transition(line, reward))
}

fn transition(line: &str, reward: RewardKind) -> Result<String, String> {
    let req: TransitionRequest = parse_object(line)?;
    let n = int_field(req.n, "n")?;
    let m = int_field(req.m, "m")?;
    let task = Task::from_i64(n, m).map_err(|e| e.to_string())?;
    let state = task
        .state_from_slice(&int_array(req.state, "state")?)
        .map_err(|e| e.to_string())?;
    let action = task
        .action(int_field(req.action, "action")?)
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
/// `{"cmd":"valid_actions"}` and `{"cmd":"render"}`; with noise, `reset`, `step`,
/// `valid_actions` and `render` answer on the observation, and three more requests expose the
/// model: `{"cmd":"true_state"}` (the state that drives the dynamics), `{"cmd":"outcomes",
/// "action":A[,"state":[...]]}` (every true next state of a state and action with its
/// probability, reward and termination: the current true state when `state` is not given) and
/// `{"cmd":"observations"[,"state":[...]]}` (the sensor model: every observation of a true
/// state with its probability).
pub struct Session {
    env: TimeLimit<PickPlace>,
    started: bool,
}

#[derive(Clone, Copy, PartialEq)]
enum Command {
    Reset,
    Step,
    ValidActions,
    Render,
    TrueState,
    Outcomes,
    Observations,
}

const COMMANDS: &str = "\"reset\", \"step\", \"valid_actions\", \"render\", \"true_state\", \
                        \"outcomes\", \"observations\"";

impl Session {
    /// A session on `task`; episodes are truncated after `max_steps` steps when given.
    pub fn new(task: Task, reward: RewardKind, max_steps: Option<u32>) -> Self {
        let env = PickPlace::new(task, reward, Default::default());
        Session {
            env: TimeLimit::new(env, max_steps.unwrap_or(u32::MAX)),
            started: false,
        }
    }

    /// A session on `task` under `noise` (checked against the task).
    pub fn with_noise(
        task: Task,
        reward: RewardKind,
        max_steps: Option<u32>,
        noise: Noise,
    ) -> Result<Self, noise::NoiseError> {
        let env = PickPlace::with_noise(task, reward, Default::default(), noise)?;
        Ok(Session {
            env: TimeLimit::new(env, max_steps.unwrap_or(u32::MAX)),
            started: false,
        })
    }

    /// The state a model request asks about: its `state` field, or the current true state.
    fn model_state(&self, raw: Option<&RawValue>, name: &str) -> Result<State, String> {
        match raw {
            Some(_) => self
                .env
                .env
                .task
                .state_from_slice(&int_array(raw, "state")?)
                .map_err(|e| e.to_string()),
            None if self.started => Ok(self.env.true_state()),
            None => Err(format!(
                "no episode yet: give \"state\" or send {{\"cmd\":\"reset\"}} before {name:?}"
            )),
        }
    }

    /// Answers one request line.
    pub fn handle(&mut self, line: &str) -> String {
        reply(self.command(line))
    }

    fn command(&mut self, line: &str) -> Result<String, String> {
        let req: SessionRequest = parse_object(line)?;
        let task = self.env.env.task;
        let raw = req
            .cmd
            .ok_or_else(|| format!("missing field \"cmd\": expected one of {COMMANDS}"))?
            .get();
        let name: String = serde_json::from_str(raw)
            .map_err(|_| format!("field \"cmd\" must be a string, got {}", quote(raw)))?;
        let cmd = match name.as_str() {
            "reset" => Command::Reset,
            "step" => Command::Step,
            "valid_actions" => Command::ValidActions,
            "render" => Command::Render,
            "true_state" => Command::TrueState,
            "outcomes" => Command::Outcomes,
            "observations" => Command::Observations,
            _ => return Err(format!("unknown cmd {name:?}: expected one of {COMMANDS}")),
        };
        let model = matches!(cmd, Command::Outcomes | Command::Observations);
        if cmd != Command::Reset && !model && !self.started {
            return Err(format!(
                "no episode yet: send {{\"cmd\":\"reset\"}} before {name:?}"
            ));
        }
        match cmd {
            Command::Reset => {
                let seed = match req.seed.map(RawValue::get) {
                    None | Some("null") => None,
                    Some(text) => Some(seed_value(text)?),
                };
                let state = self.env.reset(seed);
                self.started = true;
                to_line(&serde_json::json!({ "state": task.state_vec(&state) }))
            }
            Command::Step => {
                let action = task
                    .action(int_field(req.action, "action")?)
                    .map_err(|e| e.to_string())?;
                let step = self.env.step(action.index());
                to_line(&StepReply {
                    state: task.state_vec(&step.state),
                    reward: step.reward,
                    terminated: step.terminated,
                    truncated: step.truncated,
                })
            }
            Command::ValidActions => to_line(&serde_json::json!({
                "valid_actions": task.valid_action_numbers(&self.env.state())
            })),
            Command::Render => {
                to_line(&serde_json::json!({ "render": task.render(&self.env.state()) }))
            }
            Command::TrueState => to_line(&serde_json::json!({
                "true_state": task.state_vec(&self.env.true_state())
            })),
            Command::Outcomes => {
                let state = self.model_state(req.state, &name)?;
                let action = task
                    .action(int_field(req.action, "action")?)
                    .map_err(|e| e.to_string())?;
                let reward = self.env.env.reward;
                let outcomes: Vec<OutcomeReply> =
                    noise::outcomes(task, self.env.env.noise(), &state, action)
                        .iter()
                        .map(|o| OutcomeReply {
                            state: task.state_vec(&o.state),
                            probability: o.probability,
                            reward: reward.reward(&state, action, &o.state),
                            terminated: pick_place::is_done(&o.state),
                        })
                        .collect();
                to_line(&OutcomesReply { outcomes })
            }
            Command::Observations => {
                let state = self.model_state(req.state, &name)?;
                let (n, m) = (task.objects() as u32, task.locations() as u64);
                let bound = (m - n as u64 + 1).checked_pow(n).unwrap_or(u64::MAX);
                let noise = self.env.env.noise();
                if noise.has_sensor() && bound > MAX_OBSERVATIONS {
                    return Err(format!(
                        "the observations of a ({n},{m}) state number up to {bound}, more than \
                         the limit of {MAX_OBSERVATIONS}: sample them with reset and step instead"
                    ));
                }
                let observations: Vec<ObservationReply> = noise::observations(task, noise, &state)
                    .iter()
                    .map(|o| ObservationReply {
                        state: task.state_vec(&o.state),
                        probability: o.probability,
                    })
                    .collect();
                to_line(&ObservationsReply { observations })
            }
        }
    }
}

/// Reads request lines from `input` until it ends, writing one answer line per request to
/// `output` (`answer` turns a line, without its newline, into the answer).
///
/// Lines of JSON whitespace only (space, tab, CR) are skipped; every other line is answered:
/// invalid UTF-8 and lines longer than [`MAX_LINE_BYTES`] with an error (a long line is read
/// through and dropped, never held whole). The output is flushed before every read that could
/// wait for input, so a lockstep driver gets each answer at once, while a piped batch is
/// flushed once per buffer of input.
pub fn serve_lines<R: Read, W: Write>(
    input: R,
    output: &mut W,
    mut answer: impl FnMut(&str) -> String,
) -> io::Result<()> {
    let mut input = BufReader::with_capacity(READ_BUFFER, input);
    let mut line = Vec::new();
    loop {
        // Reading on needs more input unless a whole line is buffered: hand over the answers.
        if !input.buffer().contains(&b'\n') {
            output.flush()?;
        }
        line.clear();
        let limit = MAX_LINE_BYTES as u64 + 1;
        if input.by_ref().take(limit).read_until(b'\n', &mut line)? == 0 {
            return output.flush();
        }
        let reply = if line.last() == Some(&b'\n') || line.len() <= MAX_LINE_BYTES {
            if line.last() == Some(&b'\n') {
                line.pop();
            }
            answer_bytes(&line, &mut answer)
        } else {
            input.skip_until(b'\n')?;
            Some(reply(Err(format!(
                "line longer than {MAX_LINE_BYTES} bytes (the bound is 1 MiB): skipped to \
                 the next newline"
            ))))
        };
        if let Some(reply) = reply {
            output.write_all(reply.as_bytes())?;
            output.write_all(b"\n")?;
        }
    }
}

/// The answer to one line (without its newline), `None` for JSON whitespace only.
fn answer_bytes(line: &[u8], answer: &mut impl FnMut(&str) -> String) -> Option<String> {
    if line.iter().all(|b| matches!(b, b' ' | b'\t' | b'\r')) {
        return None;
    }
    Some(match std::str::from_utf8(line) {
        Ok(line) => answer(line),
        Err(e) => reply(Err(format!("line is not valid UTF-8: {e}"))),
    })
}

fn reply(result: Result<String, String>) -> String {
    result.unwrap_or_else(|error| {
        serde_json::to_string(&ErrorReply { error: &error }).expect("a string serialises")
    })
}

fn to_line<T: Serialize>(value: &T) -> Result<String, String> {
    serde_json::to_string(value).map_err(|e| format!("cannot write the answer: {e}"))
}

/// At most [`QUOTE_CHARS`] characters of `text`, for an error message.
fn quote(text: &str) -> String {
    let text = text.trim_matches([' ', '\t', '\r', '\n']);
    match text.char_indices().nth(QUOTE_CHARS) {
        None => text.to_string(),
        Some((cut, _)) => format!("{}... ({} bytes)", &text[..cut], text.len()),
    }
}

/// A request object. A JSON array is refused even where serde would read it as a struct, and
/// so is a field given twice.
fn parse_object<'a, T: Deserialize<'a>>(line: &'a str) -> Result<T, String> {
    if !line.trim_start_matches([' ', '\t', '\r']).starts_with('{') {
        return Err(match serde_json::from_str::<IgnoredAny>(line) {
            Ok(_) => format!("expected a JSON object, got {}", quote(line)),
            Err(e) => format!("invalid JSON ({e}): {}", quote(line)),
        });
    }
    serde_json::from_str(line).map_err(|e| match e.classify() {
        Category::Data => format!("bad request: {e}"),
        _ => format!("invalid JSON ({e}): {}", quote(line)),
    })
}

/// Why a JSON value's text is not an acceptable integer.
#[derive(Debug, PartialEq)]
enum NotInteger {
    /// Not a number, or a number with a non-zero fraction.
    Fraction,
    /// An integer beyond ±(2^127 − 1), or beyond ±2^53 when written with a fraction or an
    /// exponent.
    TooLarge { float_notation: bool },
}

/// The integer the JSON text `text` denotes, read exactly from its digits: a plain integer
/// literal (`3`, `-12`, any length up to 2^127), or a number with a fraction or an exponent
/// (`3.0`, `3e0`, `0.3e1`) whose exact decimal value is an integer of magnitude at most
/// [`MAX_FLOAT_INTEGER`]. `0.9999999999999999`, `1.0000000000000002`, `2.5`, `1e400`, strings
/// and every other value are refused.
fn exact_integer(text: &str) -> Result<i128, NotInteger> {
    let b = text.trim_matches([' ', '\t', '\r', '\n']).as_bytes();
    // The common cases: 0 and short plain integers.
    if b == b"0" {
        return Ok(0);
    }
    if let [first @ b'1'..=b'9', rest @ ..] = b
        && rest.len() < 18
        && rest.iter().all(u8::is_ascii_digit)
    {
        let v = rest.iter().fold(i128::from(first - b'0'), |acc, d| {
            acc * 10 + i128::from(d - b'0')
        });
        return Ok(v);
    }
    let digits_from = |i: usize| i + b[i..].iter().take_while(|d| d.is_ascii_digit()).count();
    let negative = b.first() == Some(&b'-');
    let int_start = usize::from(negative);
    let int_end = digits_from(int_start);
    let int = &b[int_start..int_end];
    if int.is_empty() || (int.len() > 1 && int[0] == b'0') {
        return Err(NotInteger::Fraction);
    }
    let mut i = int_end;
    let mut frac: &[u8] = &[];
    let mut float_notation = false;
    if b.get(i) == Some(&b'.') {
        let end = digits_from(i + 1);
        frac = &b[i + 1..end];
        if frac.is_empty() {
            return Err(NotInteger::Fraction);
        }
        float_notation = true;
        i = end;
    }
    // The exponent saturates far beyond any digit count a line can hold.
    let mut exponent: i64 = 0;
    if matches!(b.get(i), Some(b'e' | b'E')) {
        float_notation = true;
        i += 1;
        let sign = match b.get(i) {
            Some(b'-') => -1,
            Some(b'+') => 1,
            _ => 0,
        };
        if sign != 0 {
            i += 1;
        }
        let end = digits_from(i);
        if end == i {
            return Err(NotInteger::Fraction);
        }
        for &d in &b[i..end] {
            exponent = (exponent * 10 + i64::from(d - b'0')).min(1 << 40);
        }
        exponent *= if sign < 0 { -1 } else { 1 };
        i = end;
    }
    if i != b.len() {
        return Err(NotInteger::Fraction);
    }
    // The value is digits × 10^scale, digits being the integer part followed by the fraction.
    let digits = || int.iter().chain(frac).map(|d| d - b'0');
    let count = int.len() + frac.len();
    let scale = exponent - frac.len() as i64;
    let too_large = NotInteger::TooLarge { float_notation };
    let magnitude = if digits().all(|d| d == 0) {
        0
    } else if scale < 0 {
        // Integral only if the last −scale digits are all zero.
        let dropped = usize::try_from(-scale).unwrap_or(usize::MAX);
        if dropped >= count || digits().skip(count - dropped).any(|d| d != 0) {
            return Err(NotInteger::Fraction);
        }
        digits()
            .take(count - dropped)
            .try_fold(0i128, |acc, d| acc.checked_mul(10)?.checked_add(d.into()))
            .ok_or(too_large)?
    } else {
        let mantissa = digits()
            .try_fold(0i128, |acc, d| acc.checked_mul(10)?.checked_add(d.into()))
            .ok_or(too_large)?;
        u32::try_from(scale)
            .ok()
            .and_then(|s| 10i128.checked_pow(s))
            .and_then(|p| mantissa.checked_mul(p))
            .ok_or(NotInteger::TooLarge { float_notation })?
    };
    if float_notation && magnitude > i128::from(MAX_FLOAT_INTEGER) {
        return Err(NotInteger::TooLarge { float_notation });
    }
    Ok(if negative { -magnitude } else { magnitude })
}

/// `text`, given for `what` (named only when it is wrong), as an integer in `lo..=hi`.
fn integer_in(
    text: &str,
    what: impl FnOnce() -> String,
    lo: i128,
    hi: i128,
) -> Result<i128, String> {
    let (expected, note) = match exact_integer(text) {
        Ok(v) if (lo..=hi).contains(&v) => return Ok(v),
        Ok(_)
        | Err(NotInteger::TooLarge {
            float_notation: false,
        }) => (format!("an integer in {lo}..={hi}"), String::new()),
        Err(NotInteger::TooLarge {
            float_notation: true,
        }) => (
            "an integer".to_string(),
            format!(
                " (written with a fraction or an exponent, an integer must be at most \
                 2^53 = {MAX_FLOAT_INTEGER} in magnitude)"
            ),
        ),
        Err(NotInteger::Fraction) => ("an integer".to_string(), String::new()),
    };
    Err(format!(
        "{} must be {expected}, got {}{note}",
        what(),
        quote(text)
    ))
}

/// A seed: any u64.
fn seed_value(text: &str) -> Result<u64, String> {
    let v = integer_in(text, || "field \"seed\"".into(), 0, u64::MAX.into())?;
    Ok(u64::try_from(v).expect("in range"))
}

fn int_value(text: &str, what: impl FnOnce() -> String) -> Result<i64, String> {
    let v = integer_in(text, what, i64::MIN.into(), i64::MAX.into())?;
    Ok(i64::try_from(v).expect("in range"))
}

fn int_field(raw: Option<&RawValue>, name: &str) -> Result<i64, String> {
    let raw = raw.ok_or_else(|| format!("missing field {name:?}"))?;
    int_value(raw.get(), || format!("field {name:?}"))
}

fn int_array(raw: Option<&RawValue>, name: &str) -> Result<Vec<i64>, String> {
    let raw = raw.ok_or_else(|| format!("missing field {name:?}"))?.get();
    let items: Vec<&RawValue> = serde_json::from_str(raw).map_err(|_| {
        format!(
            "field {name:?} must be an array of integers, got {}",
            quote(raw)
        )
    })?;
    items
        .iter()
        .enumerate()
        .map(|(i, x)| int_value(x.get(), || format!("{name}({})", i + 1)))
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
        assert!(t("[1,2]").contains("expected a JSON object, got [1,2]"));
        // serde would read an array as a struct by position: refused all the same.
        assert!(t("[1,3,[1,0,2,3],1]").contains("expected a JSON object"));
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
        assert!(
            t(r#"{"n":1,"n":1,"m":3,"state":[1,0,2,3],"action":1}"#)
                .contains("duplicate field `n`")
        );
        assert!(
            t(r#"{"n":1,"m":3,"state":[1,0,2,3],"action":null}"#)
                .contains("field \\\"action\\\" must be an integer, got null")
        );
        assert!(t(r#"{"n":1,"m":3,"state":5,"action":1}"#).contains("must be an array"));
    }

    #[test]
    fn integers_are_read_exactly_from_their_digits() {
        // Each accepted text is an integer by decimal arithmetic, done by hand.
        for (text, v) in [
            ("3", 3),
            ("-12", -12),
            ("-0", 0),
            ("3.0", 3),
            ("3.000", 3),
            ("3e0", 3),
            ("0.3e1", 3),
            ("30E-1", 3),
            ("300e-2", 3),
            ("1e2", 100),
            ("0e999999999999999999999", 0),
            ("0.0", 0),
            ("-0.0", 0),
            ("9007199254740992.0", 1 << 53),
            ("18446744073709551615", u64::MAX.into()),
            (" 7 ", 7),
        ] {
            assert_eq!(exact_integer(text), Ok(v), "{text}");
        }
        for text in [
            "0.9999999999999999",
            "1.0000000000000002",
            // Rounds to the double 1.0, but is not the integer 1.
            "1.00000000000000000001",
            "2.5",
            "1e-1",
            "1e-99999999999999999999",
            "\"3\"",
            "null",
            "true",
            "[3]",
            "NaN",
            "Infinity",
            "-",
            "01",
            "+3",
            "3.",
            ".3",
            "3e",
            "3e+",
            "",
            "3 4",
        ] {
            assert_eq!(exact_integer(text), Err(NotInteger::Fraction), "{text}");
        }
        let big = |float_notation| Err(NotInteger::TooLarge { float_notation });
        assert_eq!(exact_integer("1e400"), big(true));
        assert_eq!(exact_integer("9007199254740993.0"), big(true));
        assert_eq!(exact_integer("1.152921504606847E+18"), big(true));
        assert_eq!(exact_integer(&"9".repeat(40)), big(false));
        assert_eq!(
            exact_integer("170141183460469231731687303715884105728"),
            big(false)
        );
    }

    #[test]
    fn integer_fields_refuse_inexact_and_huge_numbers_naming_them() {
        let t = |action: &str| {
            transition_line(
                &format!(r#"{{"n":1,"m":3,"state":[1,0,2,3],"action":{action}}}"#),
                RewardKind::Shaped,
            )
        };
        assert!(t("3.0").contains("next_state"));
        assert!(t("0.3e1").contains("next_state"));
        for bad in ["0.9999999999999999", "1.0000000000000002", "1e400"] {
            let got = t(bad);
            assert!(
                got.contains(&format!("must be an integer, got {bad}")),
                "{got}"
            );
        }
        assert!(t("99999999999999999999").contains(
            "must be an integer in -9223372036854775808..=9223372036854775807, got 99999999999999999999"
        ));
        assert!(t("1e16").contains(
            "got 1e16 (written with a fraction or an exponent, an integer must be at most 2^53"
        ));
        assert!(t("NaN").starts_with(r#"{"error":"invalid JSON"#));
        assert!(t("-Infinity").starts_with(r#"{"error":"invalid JSON"#));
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
        assert_eq!(start, s.handle(r#"{"cmd":"reset","seed":7.0}"#));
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
            s.handle(r#"{"cmd":"re\u0073et","seed":null}"#)
                .starts_with(r#"{"state":"#)
        );
        assert!(
            !s.handle(r#"{"cmd":"reset","seed":18446744073709551615}"#)
                .contains("error")
        );
        for bad in ["-1", "18446744073709551616", "0.5", "\"7\""] {
            let got = s.handle(&format!(r#"{{"cmd":"reset","seed":{bad}}}"#));
            assert!(
                got.contains("field \\\"seed\\\" must be an integer")
                    && got.contains(&format!("got {}", bad.replace('"', "\\\""))),
                "{got}"
            );
        }
        assert!(s.handle(r#"{"cmd":3}"#).contains("must be a string, got 3"));
    }

    #[test]
    fn an_unknown_cmd_is_named_before_an_episode_exists() {
        let mut s = Session::new(Task::new(1, 3).unwrap(), RewardKind::Shaped, None);
        assert!(
            s.handle(r#"{"cmd":"fly"}"#)
                .contains("unknown cmd \\\"fly\\\"")
        );
    }

    fn serve(input: &[u8]) -> Vec<String> {
        let mut out = Vec::new();
        serve_lines(input, &mut out, |l| transition_line(l, RewardKind::Shaped)).unwrap();
        String::from_utf8(out)
            .unwrap()
            .lines()
            .map(String::from)
            .collect()
    }

    #[test]
    fn serve_lines_answers_each_line_and_skips_json_whitespace_only() {
        let mut input = "{\"n\":1,\"m\":3,\"state\":[2,0,2,3],\"action\":1}\r\n\n \t\r\n"
            .as_bytes()
            .to_vec();
        input.extend("\u{a0}\n\u{200b}\n\x0c\n".as_bytes());
        input.extend(b"\xff\n{}");
        let lines = serve(&input);
        assert_eq!(lines.len(), 6, "{lines:?}");
        assert_eq!(
            lines[0],
            r#"{"next_state":[2,1,0,3],"reward":-1.0,"done":false}"#
        );
        // NBSP, zero-width space and form feed are not JSON whitespace: errors, not skipped.
        for line in &lines[1..4] {
            assert!(line.starts_with(r#"{"error":"invalid JSON"#), "{line}");
        }
        assert!(lines[4].contains("not valid UTF-8"));
        // The last line needs no newline.
        assert!(lines[5].contains("missing field"), "{}", lines[5]);
    }

    #[test]
    fn serve_lines_skips_an_overlong_line_and_goes_on() {
        let good = r#"{"n":1,"m":3,"state":[2,0,2,3],"action":1}"#;
        // Exactly at the bound: read (and refused as JSON); one byte over: skipped.
        let at = " ".repeat(MAX_LINE_BYTES - 1) + "x";
        let over = "x".repeat(MAX_LINE_BYTES + 1);
        let input = format!("{at}\n{over}\n{good}\n{over}");
        let lines = serve(input.as_bytes());
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert!(lines[0].contains("invalid JSON"), "{}", lines[0]);
        // The error quotes the line only in part.
        assert!(lines[0].len() < 400, "{}", lines[0]);
        assert!(
            lines[1].contains("longer than 1048576 bytes"),
            "{}",
            lines[1]
        );
        assert!(lines[2].starts_with(r#"{"next_state""#), "{}", lines[2]);
        assert_eq!(lines[3], lines[1]);
    }

    #[test]
    fn deep_nesting_is_answered_not_recursed_into() {
        let deep = format!("{}{}", "[".repeat(100_000), "]".repeat(100_000));
        let t = |line: String| transition_line(&line, RewardKind::Shaped);
        let state = t(format!(r#"{{"n":1,"m":3,"state":{deep},"action":1}}"#));
        assert!(
            state.contains("state(1) must be an integer, got [[[["),
            "{state}"
        );
        assert!(state.len() < 400, "the value is quoted in part: {state}");
        let ignored = t(format!(
            r#"{{"n":1,"m":3,"state":[2,0,2,3],"action":1,"x":{deep}}}"#
        ));
        assert!(
            ignored.starts_with(r#"{"next_state":[2,1,0,3]"#),
            "{ignored}"
        );
        assert!(t(deep.clone()).contains("expected a JSON object"));
        assert!(t("[".repeat(100_000)).contains("invalid JSON"));
    }

    #[test]
    fn quotes_are_cut_to_a_readable_length() {
        assert_eq!(quote("short"), "short");
        let long = "é".repeat(100);
        assert_eq!(quote(&long), format!("{}... (200 bytes)", "é".repeat(80)));
    }
}
