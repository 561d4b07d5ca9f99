//! Robustness of the JSON-lines protocol (`pickplace env transition | serve`) under random,
//! mutated and hostile lines. Every line but one of JSON whitespace gets exactly one answer line,
//! which is valid JSON; a line the protocol must refuse gets `{"error":"..."}`; a well-formed
//! request gets the answer of the env's pure functions (`transition`, `shaped_reward`,
//! `sparse_reward`, `is_done`) as oracle, the reward equal bit for bit once the printed decimal is
//! parsed back. A `serve` session is followed by a model that steps the same pure functions.
//!
//! The property tests run in-process through `serve_lines` (quick); one fixed batch and the long
//! mode go through the real binary, where a missing answer is a hang (a timeout) and a dead
//! process a panic. Long mode, by hand (counts printed at the end):
//!
//! ```text
//! cargo test --release --test protocol_robustness -- --ignored --nocapture
//! PICKPLACE_ROBUSTNESS_LINES=3000000 cargo test --release --test protocol_robustness -- --ignored --nocapture
//! ```

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use pickplace_rl::env::pick_place::{self, Action, State};
use pickplace_rl::env::{RewardKind, Task};
use pickplace_rl::protocol::{self, MAX_LINE_BYTES, Session};
use proptest::collection::{SizeRange, vec};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use serde::Deserialize;
use serde::de::IgnoredAny;
use serde_json::value::RawValue;

/// How long the binary may take over one answer before it counts as a hang.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

// ---------------------------------------------------------------------------------------------
// What a line says, as data (so proptest can shrink it), and how it is written.

/// Ways to write an integer that all denote it exactly (`3`, `3.0`, `3.000`, `3e0`, `0.3e1`,
/// `30E-1`); the float forms only for magnitudes up to 2^53, as the protocol documents.
#[derive(Clone, Copy, Debug)]
enum Spelling {
    Plain,
    PointZero,
    PointZeros,
    ExpZero,
    Shifted,
    NegExp,
}

fn spelling() -> impl Strategy<Value = Spelling> {
    prop_oneof![
        6 => Just(Spelling::Plain),
        1 => Just(Spelling::PointZero),
        1 => Just(Spelling::PointZeros),
        1 => Just(Spelling::ExpZero),
        1 => Just(Spelling::Shifted),
        1 => Just(Spelling::NegExp),
    ]
}

fn spell(v: i128, s: Spelling) -> String {
    if v.unsigned_abs() > 1 << 53 {
        return v.to_string();
    }
    let (sign, digits) = if v < 0 {
        ("-", (-v).to_string())
    } else {
        ("", v.to_string())
    };
    match s {
        Spelling::Plain => v.to_string(),
        Spelling::PointZero => format!("{v}.0"),
        Spelling::PointZeros => format!("{v}.000"),
        Spelling::ExpZero => format!("{v}E+0"),
        // 0.312e3 = 312; 0.0e1 = 0.
        Spelling::Shifted => format!("{sign}0.{digits}e{}", digits.len()),
        // 3120E-1 = 312; 0E-1 = 0.
        Spelling::NegExp if v == 0 => "0E-1".into(),
        Spelling::NegExp => format!("{v}0E-1"),
    }
}

/// Values an integer field must refuse, whatever the field.
#[derive(Clone, Copy, Debug)]
enum Bad {
    Half,
    BelowOne,
    AboveOne,
    Tiny,
    Huge,
    HugeNegative,
    BeyondRange,
    FloatBeyond2p53,
    Str,
    Null,
    True,
    Array,
    Object,
    NaN,
    Infinity,
    LeadingZero,
    Plus,
    TrailingDot,
    LeadingDot,
    Hex,
}

fn bad() -> impl Strategy<Value = Bad> {
    use Bad::*;
    proptest::sample::select(vec![
        Half,
        BelowOne,
        AboveOne,
        Tiny,
        Huge,
        HugeNegative,
        BeyondRange,
        FloatBeyond2p53,
        Str,
        Null,
        True,
        Array,
        Object,
        NaN,
        Infinity,
        LeadingZero,
        Plus,
        TrailingDot,
        LeadingDot,
        Hex,
    ])
}

/// The text of `bad` standing in for the value `v`; `seed` fields are u64, others i64.
fn bad_text(v: i128, bad: Bad, seed: bool) -> String {
    let a = v.unsigned_abs();
    match bad {
        Bad::Half => format!("{v}.5"),
        Bad::BelowOne => "0.9999999999999999".into(),
        Bad::AboveOne => "1.0000000000000002".into(),
        // Rounds to the double v, but is not the integer v.
        Bad::Tiny => format!("{v}.00000000000000000001"),
        Bad::Huge => "1e400".into(),
        Bad::HugeNegative => "-1e400".into(),
        Bad::BeyondRange if seed => "18446744073709551616".into(),
        Bad::BeyondRange => "-9223372036854775809".into(),
        // An integer, but written as a float above 2^53.
        Bad::FloatBeyond2p53 => "1e16".into(),
        Bad::Str => format!("\"{v}\""),
        // A null seed means "no seed": for a seed, a negative one instead.
        Bad::Null if seed => "-1".into(),
        Bad::Null => "null".into(),
        Bad::True => "true".into(),
        Bad::Array => format!("[{v}]"),
        Bad::Object => "{}".into(),
        Bad::NaN => "NaN".into(),
        Bad::Infinity => "-Infinity".into(),
        Bad::LeadingZero => format!("0{a}"),
        Bad::Plus => format!("+{a}"),
        Bad::TrailingDot => format!("{v}."),
        Bad::LeadingDot => format!(".{a}"),
        Bad::Hex => format!("0x{a:x}"),
    }
}

/// A field the protocol does not read, to be ignored (any valid JSON).
fn extra() -> impl Strategy<Value = (String, String)> {
    let keys = [
        "extra", "id", "note", "ñ", "", "N", "Action", "state_", "cmd2",
    ];
    let values = [
        "1",
        "\"x\"",
        "null",
        "[1,2,{\"a\":[]}]",
        "{}",
        "1e400",
        "true",
        "-0.5",
        "\"\\ud800\"",
        "\"\\u00e9\\n\"",
        "\"é 字 🦀\"",
    ];
    (
        proptest::sample::select(keys.to_vec()),
        proptest::sample::select(values.to_vec()),
    )
        .prop_map(|(k, v)| (k.to_string(), v.to_string()))
}

/// Breakage below the JSON: the line stops being a JSON object, or stops being read whole.
#[derive(Clone, Debug)]
enum Wreck {
    /// Cut the line inside the object (before its closing brace).
    Truncate(Index),
    /// Something after the object.
    Trailing(usize),
    /// A space that JSON does not allow, at the start, after `{` or at the end.
    Space(usize, usize),
    /// A byte that is never valid UTF-8 (or a continuation byte out of place).
    InvalidUtf8(u8, Index),
    /// The whole object inside an array.
    InArray,
    /// A single quote for the first double quote.
    SingleQuote,
    /// A comment first.
    Comment,
    /// The whole line spaces only: skipped if all are JSON's (space, tab, CR), else refused.
    Blank(Vec<usize>),
    /// Longer than the line bound (by padding an ignored field).
    Overlong,
    /// A random byte changed, inserted or deleted (not a newline): the protocol may accept or
    /// refuse the result, but must answer it once, in JSON.
    Mutate(Mutation),
}

#[derive(Clone, Debug)]
enum Mutation {
    Flip(Index, u8),
    Insert(Index, u8),
    Delete(Index),
}

const TRAILING: [&str; 9] = [
    " x", "}", ",", "{}", " 1", "\u{a0}", "\u{feff}", "]", "\"\"",
];
const NOT_JSON_SPACE: [&str; 10] = [
    "\u{a0}", "\u{200b}", "\u{feff}", "\x0c", "\x0b", "\0", "\u{85}", "\u{3000}", "\u{2028}",
    "\u{2029}",
];
const JSON_SPACE: [&str; 3] = [" ", "\t", "\r"];
const NEVER_UTF8: [u8; 7] = [0x80, 0xbf, 0xc0, 0xc1, 0xf5, 0xfe, 0xff];

fn wreck() -> impl Strategy<Value = Wreck> {
    prop_oneof![
        3 => any::<Index>().prop_map(Wreck::Truncate),
        1 => (0..TRAILING.len()).prop_map(Wreck::Trailing),
        2 => (0..NOT_JSON_SPACE.len(), 0..3usize).prop_map(|(k, at)| Wreck::Space(k, at)),
        1 => (proptest::sample::select(NEVER_UTF8.to_vec()), any::<Index>())
            .prop_map(|(b, at)| Wreck::InvalidUtf8(b, at)),
        1 => Just(Wreck::InArray),
        1 => Just(Wreck::SingleQuote),
        1 => Just(Wreck::Comment),
        1 => vec(0..JSON_SPACE.len() + NOT_JSON_SPACE.len(), 0..4).prop_map(Wreck::Blank),
        6 => mutation().prop_map(Wreck::Mutate),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let byte = any::<u8>().prop_map(|b| if b == b'\n' { b'x' } else { b });
    prop_oneof![
        (any::<Index>(), byte.clone()).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<Index>(), byte).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<Index>().prop_map(Mutation::Delete),
    ]
}

/// How an object is written: field order, whitespace, escaped keys, ignored fields, and
/// breakage below the JSON level.
#[derive(Clone, Debug)]
struct Form {
    order: Vec<u8>,
    spaces: Vec<u8>,
    escaped: bool,
    extras: Vec<(String, String)>,
    wreck: Option<Wreck>,
}

fn form() -> impl Strategy<Value = Form> {
    (
        vec(any::<u8>(), 8),
        vec(0u8..8, 1..6),
        prop::bool::weighted(0.15),
        vec(extra(), 0..3),
        prop_oneof![5 => Just(None), 2 => wreck().prop_map(Some)],
        // One over-long line (a MiB of input) in about a thousand.
        prop::bool::weighted(0.001),
    )
        .prop_map(|(order, spaces, escaped, extras, wreck, overlong)| Form {
            order,
            spaces,
            escaped,
            extras,
            wreck: if overlong {
                Some(Wreck::Overlong)
            } else {
                wreck
            },
        })
}

/// Writes JSON with whitespace (only JSON's: space, tab, CR) drawn from `spaces`.
struct Writer<'a> {
    out: String,
    spaces: &'a [u8],
    next: usize,
}

impl Writer<'_> {
    fn space(&mut self) {
        let s = match self.spaces[self.next % self.spaces.len()] {
            0..=3 => "",
            4 => " ",
            5 => "\t",
            6 => "\r",
            _ => "  \t ",
        };
        self.next += 1;
        self.out.push_str(s);
    }
}

/// `{"key": value, ...}` as `form` writes it; `fields` keep their text. Returns the line and
/// the byte offset just past its closing brace.
fn render(fields: &[(String, String)], form: &Form) -> (Vec<u8>, usize) {
    let mut all: Vec<(String, String)> = fields.to_vec();
    all.extend(form.extras.iter().cloned());
    if form
        .wreck
        .as_ref()
        .is_some_and(|w| matches!(w, Wreck::Overlong))
    {
        all.push((
            "pad".into(),
            format!("\"{}\"", "x".repeat(MAX_LINE_BYTES + 1)),
        ));
    }
    // A stable shuffle: sort by a key per position.
    let mut keyed: Vec<(u8, usize, (String, String))> = all
        .into_iter()
        .enumerate()
        .map(|(i, f)| (form.order[i % form.order.len()], i, f))
        .collect();
    keyed.sort_by_key(|&(k, i, _)| (k, i));
    let mut w = Writer {
        out: String::new(),
        spaces: &form.spaces,
        next: 0,
    };
    w.space();
    w.out.push('{');
    for (i, (_, _, (key, value))) in keyed.iter().enumerate() {
        if i > 0 {
            w.out.push(',');
        }
        w.space();
        w.out.push('"');
        w.out.push_str(&escape_first(key, form.escaped));
        w.out.push('"');
        w.space();
        w.out.push(':');
        w.space();
        // Arrays get inner whitespace too.
        if value.starts_with('[') && !value.contains('"') {
            let inner = &value[1..value.len() - 1];
            w.out.push('[');
            for (j, item) in inner.split(',').filter(|s| !s.is_empty()).enumerate() {
                if j > 0 {
                    w.space();
                    w.out.push(',');
                }
                w.space();
                w.out.push_str(item);
            }
            w.space();
            w.out.push(']');
        } else {
            w.out.push_str(value);
        }
        w.space();
    }
    w.out.push('}');
    let end = w.out.len();
    w.space();
    (w.out.into_bytes(), end)
}

/// `s` with its first character as a `\uXXXX` escape when `escaped` (JSON reads them alike).
fn escape_first(s: &str, escaped: bool) -> String {
    match s.chars().next() {
        Some(c) if escaped && (c as u32) < 0x10000 => {
            format!("\\u{:04x}{}", c as u32, &s[c.len_utf8()..])
        }
        _ => s.to_string(),
    }
}

/// What the protocol must do with a line.
#[derive(Clone, Debug, PartialEq)]
enum Expect {
    /// JSON whitespace only: no answer.
    Skip,
    /// Refuse it: `{"error":"..."}` (naming `needle` when given).
    Error(Option<&'static str>),
    /// Mutated at random: one JSON answer, refusal or an answer checked as far as it can be.
    Any,
    /// Well-formed: the answer the oracle gives.
    Answer,
}

/// Applies `form.wreck` to a rendered line, and says what that leaves the protocol to do.
fn wrecked(line: Vec<u8>, end: usize, form: &Form) -> (Vec<u8>, Option<Expect>) {
    let error = Some(Expect::Error(None));
    let Some(wreck) = &form.wreck else {
        return (line, None);
    };
    let mut line = line;
    let expect = match wreck {
        Wreck::Truncate(at) => {
            line.truncate(at.index(end));
            if line.iter().all(|b| matches!(b, b' ' | b'\t' | b'\r')) {
                Some(Expect::Skip)
            } else {
                error
            }
        }
        Wreck::Trailing(k) => {
            line.extend(TRAILING[*k].as_bytes());
            error
        }
        Wreck::Space(k, at) => {
            let s = NOT_JSON_SPACE[*k].as_bytes();
            let pos = match at {
                0 => 0,
                1 => line.iter().position(|&b| b == b'{').unwrap() + 1,
                _ => line.len(),
            };
            line.splice(pos..pos, s.iter().copied());
            error
        }
        Wreck::InvalidUtf8(b, at) => {
            let pos = at.index(line.len() + 1);
            line.insert(pos, *b);
            Some(Expect::Error(Some("not valid UTF-8")))
        }
        Wreck::InArray => {
            line.insert(0, b'[');
            line.push(b']');
            error
        }
        Wreck::SingleQuote => {
            match line.iter().position(|&b| b == b'"') {
                Some(i) => line[i] = b'\'',
                None => line.insert(0, b'\''),
            }
            error
        }
        Wreck::Comment => {
            line.splice(0..0, *b"/* c */");
            error
        }
        Wreck::Blank(spaces) => {
            line.clear();
            for &k in spaces {
                line.extend(
                    JSON_SPACE
                        .iter()
                        .chain(&NOT_JSON_SPACE)
                        .nth(k)
                        .unwrap()
                        .as_bytes(),
                );
            }
            if spaces.iter().all(|&k| k < JSON_SPACE.len()) {
                Some(Expect::Skip)
            } else {
                error
            }
        }
        Wreck::Overlong => Some(Expect::Error(Some("longer than 1048576 bytes"))),
        Wreck::Mutate(m) => {
            match m {
                Mutation::Flip(at, b) => {
                    let i = at.index(line.len());
                    line[i] = *b;
                }
                Mutation::Insert(at, b) => line.insert(at.index(line.len() + 1), *b),
                Mutation::Delete(at) => {
                    line.remove(at.index(line.len()));
                }
            }
            if line.iter().all(|b| matches!(b, b' ' | b'\t' | b'\r')) {
                Some(Expect::Skip)
            } else {
                Some(Expect::Any)
            }
        }
    };
    (line, expect)
}

// ---------------------------------------------------------------------------------------------
// `transition` lines.

/// A valid request `{"n","m","state","action"}`, before it is broken or written.
#[derive(Clone, Debug)]
struct Request {
    n: i64,
    m: i64,
    state: Vec<i64>,
    action: i64,
}

fn task() -> impl Strategy<Value = (i64, i64)> {
    prop_oneof![
        6 => (1i64..=3).prop_flat_map(|n| (Just(n), (n + 1)..=(n + 4))),
        1 => (1i64..=8).prop_flat_map(|n| (Just(n), (n + 1)..=250)),
    ]
}

/// A state the task can be in: objects on distinct locations, at most one carried (then at
/// position 0 and named by arm_state); the arm often over an object and objects often on their
/// targets, so picks, places and finished tasks come up.
fn request() -> impl Strategy<Value = Request> {
    task()
        .prop_flat_map(|(n, m)| {
            (
                Just((n, m)),
                Just((1..=m).collect::<Vec<i64>>()).prop_shuffle(),
                1..=m,
                prop_oneof![2 => Just(0), 1 => 1..=n],
                vec((1..=m, prop::bool::weighted(0.5)), n as usize),
                prop::option::weighted(0.5, 0..n as usize),
                1..=m + 2,
            )
        })
        .prop_map(
            |((n, m), locations, arm, carried, targets, arm_on, action)| {
                let mut objects = locations[..n as usize].to_vec();
                let mut arm_pos = arm;
                if let Some(i) = arm_on {
                    arm_pos = objects[i];
                }
                if carried > 0 {
                    objects[carried as usize - 1] = 0;
                }
                let targets: Vec<i64> = targets
                    .iter()
                    .zip(&objects)
                    .map(|(&(t, on), &p)| if on && p != 0 { p } else { t })
                    .collect();
                let mut state = vec![arm_pos, carried];
                state.extend(&objects);
                state.extend(&targets);
                Request {
                    n,
                    m,
                    state,
                    action,
                }
            },
        )
}

/// Ways a request breaks the protocol's or the lesson's rules (each must be refused).
#[derive(Clone, Debug)]
enum Breach {
    /// A field's value (or a state entry's, by index) replaced by a bad value.
    Bad(Index, Bad),
    Missing(Index),
    Duplicate(Index),
    /// A value out of the task's domain, by the lesson's rules.
    Domain(Domain),
}

#[derive(Clone, Copy, Debug)]
enum Domain {
    NZero,
    NNine,
    NNegative,
    MTooSmall,
    MTooLarge,
    ActionZero,
    ActionOver,
    ActionNegative,
    ActionMax,
    StateShort,
    StateLong,
    ArmPosZero,
    ArmPosOver,
    ArmStateOver,
    ObjectOver,
    TargetZero,
    TargetOver,
    SharedLocation,
    CarryMismatch,
}

fn breach() -> impl Strategy<Value = Breach> {
    use Domain::*;
    prop_oneof![
        2 => (any::<Index>(), bad()).prop_map(|(i, b)| Breach::Bad(i, b)),
        1 => any::<Index>().prop_map(Breach::Missing),
        1 => any::<Index>().prop_map(Breach::Duplicate),
        3 => proptest::sample::select(vec![
            NZero, NNine, NNegative, MTooSmall, MTooLarge, ActionZero, ActionOver,
            ActionNegative, ActionMax, StateShort, StateLong, ArmPosZero, ArmPosOver,
            ArmStateOver, ObjectOver, TargetZero, TargetOver, SharedLocation, CarryMismatch,
        ])
        .prop_map(Breach::Domain),
    ]
}

/// A `transition` line as data.
#[derive(Clone, Debug)]
struct TransitionLine {
    request: Request,
    spellings: Vec<Spelling>,
    breach: Option<Breach>,
    form: Form,
}

fn transition_line() -> impl Strategy<Value = TransitionLine> {
    (
        request(),
        vec(spelling(), 1..8),
        prop_oneof![3 => Just(None), 2 => breach().prop_map(Some)],
        form(),
    )
        .prop_map(|(request, spellings, breach, form)| TransitionLine {
            request,
            spellings,
            breach,
            form,
        })
}

/// Breaks a valid request by the lesson's rules (each case is out of the domain by hand).
fn break_domain(r: &mut Request, d: Domain) {
    let n = r.n as usize;
    let carried = r.state[1];
    match d {
        Domain::NZero => r.n = 0,
        Domain::NNine => r.n = 9,
        Domain::NNegative => r.n = -1,
        Domain::MTooSmall => r.m = r.n,
        Domain::MTooLarge => r.m = 251,
        Domain::ActionZero => r.action = 0,
        Domain::ActionOver => r.action = r.m + 3,
        Domain::ActionNegative => r.action = -1,
        Domain::ActionMax => r.action = i64::MAX,
        Domain::StateShort => {
            r.state.pop();
        }
        Domain::StateLong => r.state.push(1),
        Domain::ArmPosZero => r.state[0] = 0,
        Domain::ArmPosOver => r.state[0] = r.m + 1,
        Domain::ArmStateOver => r.state[1] = r.n + 1,
        Domain::ObjectOver => r.state[2] = r.m + 1,
        Domain::TargetZero => r.state[2 + n] = 0,
        Domain::TargetOver => r.state[2 + n] = r.m + 1,
        Domain::SharedLocation => {
            let on_floor: Vec<usize> = (0..n).filter(|&i| r.state[2 + i] != 0).collect();
            if on_floor.len() >= 2 {
                r.state[2 + on_floor[1]] = r.state[2 + on_floor[0]];
            } else {
                break_domain(r, Domain::CarryMismatch);
            }
        }
        // arm_state names an object on the floor, or the carried object's arm_state is lost.
        Domain::CarryMismatch => r.state[1] = if carried == 0 { 1 } else { 0 },
    }
}

/// The line's bytes and what the protocol must do with it.
fn write_transition(t: &TransitionLine) -> (Vec<u8>, Expect) {
    let mut r = t.request.clone();
    if let Some(Breach::Domain(d)) = &t.breach {
        break_domain(&mut r, *d);
    }
    let mut sp = t.spellings.iter().cycle().copied();
    let mut numbers: Vec<String> = [r.n, r.m, r.action]
        .iter()
        .chain(&r.state)
        .map(|&v| spell(v.into(), sp.next().unwrap()))
        .collect();
    let mut state_text = None;
    if let Some(Breach::Bad(at, b)) = &t.breach {
        let i = at.index(numbers.len() + 1);
        if i == numbers.len() {
            // The whole state.
            state_text = Some(bad_text(r.state[0].into(), *b, false));
        } else {
            let v = *[r.n, r.m, r.action].iter().chain(&r.state).nth(i).unwrap();
            numbers[i] = bad_text(v.into(), *b, false);
        }
    }
    let state = state_text.unwrap_or_else(|| format!("[{}]", numbers[3..].join(",")));
    let mut fields = vec![
        ("n".to_string(), numbers[0].clone()),
        ("m".to_string(), numbers[1].clone()),
        ("action".to_string(), numbers[2].clone()),
        ("state".to_string(), state),
    ];
    let mut expect = match t.breach {
        None => Expect::Answer,
        Some(Breach::Bad(..)) | Some(Breach::Domain(_)) => Expect::Error(None),
        Some(Breach::Missing(_)) => Expect::Error(Some("missing field")),
        Some(Breach::Duplicate(_)) => Expect::Error(Some("duplicate field")),
    };
    match &t.breach {
        Some(Breach::Missing(at)) => {
            fields.remove(at.index(4));
        }
        Some(Breach::Duplicate(at)) => {
            let f = fields[at.index(4)].clone();
            fields.push(f);
        }
        _ => {}
    }
    let (line, end) = render(&fields, &t.form);
    let (line, wreck) = wrecked(line, end, &t.form);
    if let Some(w) = wreck {
        expect = w;
    }
    (line, expect)
}

fn state_of(n: usize, v: &[i64]) -> State {
    let mut s = State {
        arm_pos: v[0] as u8,
        arm_state: v[1] as u8,
        ..State::default()
    };
    for i in 0..n {
        s.objects_pos[i] = v[2 + i] as u8;
        s.target_pos[i] = v[2 + n + i] as u8;
    }
    s
}

fn vec_of(n: usize, s: &State) -> Vec<i64> {
    let mut v = vec![s.arm_pos as i64, s.arm_state as i64];
    v.extend(s.objects_pos[..n].iter().map(|&p| p as i64));
    v.extend(s.target_pos[..n].iter().map(|&p| p as i64));
    v
}

fn reward_of(kind: RewardKind, s: &State, a: Action, next: &State) -> f64 {
    match kind {
        RewardKind::Shaped => pick_place::shaped_reward(s, a, next),
        RewardKind::Sparse => pick_place::sparse_reward(s, a, next),
    }
}

/// The printed reward, parsed back (std's parser rounds correctly), as bits.
fn reward_bits(raw: &RawValue) -> Result<u64, String> {
    raw.get()
        .parse::<f64>()
        .map(f64::to_bits)
        .map_err(|e| format!("reward {} is not a number: {e}", raw.get()))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ErrorAnswer {
    error: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TransitionAnswer<'a> {
    next_state: Vec<i64>,
    #[serde(borrow)]
    reward: &'a RawValue,
    done: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StartAnswer {
    state: Vec<i64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StepAnswer<'a> {
    state: Vec<i64>,
    #[serde(borrow)]
    reward: &'a RawValue,
    terminated: bool,
    truncated: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ValidAnswer {
    valid_actions: Vec<i64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RenderAnswer {
    render: String,
}

/// How one answered line came out (anything else is a failure).
#[derive(Debug, PartialEq)]
enum Outcome {
    Correct,
    CleanError,
    MutantAccepted,
    MutantRefused,
}

#[derive(Debug)]
enum Failure {
    /// Not one JSON object, or not the oracle's answer, or not a proper error.
    Wrong(String),
    /// A line that must be refused was answered as if it were fine.
    Silent(String),
}

/// `Some(error)` for an error answer, `None` for any other object; `Err` unless the answer is
/// one JSON object (an error answer has exactly a non-empty `error` string).
fn parse_answer(answer: &str) -> Result<Option<String>, Failure> {
    if serde_json::from_str::<IgnoredAny>(answer).is_err() || !answer.starts_with('{') {
        return Err(Failure::Wrong(format!("not one JSON object: {answer}")));
    }
    if answer.starts_with(r#"{"error""#) {
        return match serde_json::from_str::<ErrorAnswer>(answer) {
            Ok(e) if !e.error.is_empty() => Ok(Some(e.error)),
            _ => Err(Failure::Wrong(format!(
                "a malformed error answer: {answer}"
            ))),
        };
    }
    Ok(None)
}

/// Checks the answer to a transition line against the expectation and the oracle.
fn check_transition(
    t: &TransitionLine,
    expect: &Expect,
    kind: RewardKind,
    answer: &str,
) -> Result<Outcome, Failure> {
    let error = parse_answer(answer)?;
    match (expect, error) {
        (Expect::Skip, _) => Err(Failure::Wrong(format!(
            "an answer to a blank line: {answer}"
        ))),
        (Expect::Error(needle), Some(e)) => match needle {
            Some(needle) if !e.contains(needle) => Err(Failure::Wrong(format!(
                "error without {needle:?}: {answer}"
            ))),
            _ => Ok(Outcome::CleanError),
        },
        (Expect::Error(_), None) => Err(Failure::Silent(answer.to_string())),
        (Expect::Any, Some(_)) => Ok(Outcome::MutantRefused),
        (Expect::Any, None) => match serde_json::from_str::<TransitionAnswer>(answer) {
            Ok(a) => reward_bits(a.reward)
                .map(|_| Outcome::MutantAccepted)
                .map_err(Failure::Wrong),
            Err(e) => Err(Failure::Wrong(format!("{e}: {answer}"))),
        },
        (Expect::Answer, Some(e)) => Err(Failure::Wrong(format!("refused a good line: {e}"))),
        (Expect::Answer, None) => {
            let r = &t.request;
            let n = r.n as usize;
            let s = state_of(n, &r.state);
            let a = Action::from_index(r.action as usize - 1);
            let next = pick_place::transition(&s, a);
            let reward = reward_of(kind, &s, a, &next);
            let got = serde_json::from_str::<TransitionAnswer>(answer)
                .map_err(|e| Failure::Wrong(format!("{e}: {answer}")))?;
            let bits = reward_bits(got.reward).map_err(Failure::Wrong)?;
            if got.next_state != vec_of(n, &next)
                || bits != reward.to_bits()
                || got.done != pick_place::is_done(&next)
            {
                return Err(Failure::Wrong(format!(
                    "{answer} for {r:?}: expected next {:?} reward {reward:?} done {}",
                    vec_of(n, &next),
                    pick_place::is_done(&next)
                )));
            }
            Ok(Outcome::Correct)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// `serve` lines.

#[derive(Clone, Debug)]
enum Cmd {
    Reset(Seed),
    Step(Index),
    ValidActions,
    Render,
}

#[derive(Clone, Debug)]
enum Seed {
    Absent,
    Null,
    Value(u64),
}

fn seed() -> impl Strategy<Value = Seed> {
    prop_oneof![
        1 => Just(Seed::Absent),
        1 => Just(Seed::Null),
        // A few seeds recur, so that the same seed (written differently) must give the same start.
        3 => (0u64..6).prop_map(Seed::Value),
        1 => any::<u64>().prop_map(Seed::Value),
        1 => Just(Seed::Value(u64::MAX)),
        1 => Just(Seed::Value(1 << 53)),
    ]
}

#[derive(Clone, Debug)]
enum ServeBreach {
    UnknownCmd(usize),
    CmdNotString(usize),
    MissingCmd,
    DuplicateCmd,
    /// Only for a reset with a seed, or a step: the seed's or the action's value.
    BadArg(Bad),
    /// Only for a step.
    ActionZero,
    ActionOver,
    ActionNegative,
    MissingAction,
    /// Only for a reset with a seed, or a step.
    DuplicateArg,
}

const UNKNOWN_CMDS: [&str; 7] = [
    "fly",
    "Reset",
    "reset ",
    "",
    "valid-actions",
    "steps",
    "RENDER",
];
const NOT_STRINGS: [&str; 5] = ["3", "null", "true", "[\"reset\"]", "{}"];

fn serve_breach() -> impl Strategy<Value = ServeBreach> {
    prop_oneof![
        1 => (0..UNKNOWN_CMDS.len()).prop_map(ServeBreach::UnknownCmd),
        1 => (0..NOT_STRINGS.len()).prop_map(ServeBreach::CmdNotString),
        1 => Just(ServeBreach::MissingCmd),
        1 => Just(ServeBreach::DuplicateCmd),
        3 => bad().prop_map(ServeBreach::BadArg),
        1 => Just(ServeBreach::ActionZero),
        1 => Just(ServeBreach::ActionOver),
        1 => Just(ServeBreach::ActionNegative),
        1 => Just(ServeBreach::MissingAction),
        1 => Just(ServeBreach::DuplicateArg),
    ]
}

#[derive(Clone, Debug)]
struct ServeLine {
    cmd: Cmd,
    spelling: Spelling,
    breach: Option<ServeBreach>,
    form: Form,
}

fn serve_line() -> impl Strategy<Value = ServeLine> {
    let cmd = prop_oneof![
        2 => seed().prop_map(Cmd::Reset),
        6 => any::<Index>().prop_map(Cmd::Step),
        1 => Just(Cmd::ValidActions),
        1 => Just(Cmd::Render),
    ];
    (
        cmd,
        spelling(),
        prop_oneof![4 => Just(None), 1 => serve_breach().prop_map(Some)],
        form(),
    )
        .prop_map(|(cmd, spelling, breach, form)| ServeLine {
            cmd,
            spelling,
            breach,
            form,
        })
}

/// What a serve line asks, once written, for the model to check the answer against.
#[derive(Debug, PartialEq)]
enum Asked {
    Reset(Option<u64>),
    Step(i64),
    ValidActions,
    Render,
}

/// The line's bytes, what the protocol must do with it, and what it asks if it is well-formed.
/// `m` is the session's number of locations.
fn write_serve(l: &ServeLine, m: i64) -> (Vec<u8>, Expect, Asked) {
    let (name, arg, asked): (&str, Option<(&str, i128)>, Asked) = match &l.cmd {
        Cmd::Reset(Seed::Absent) => ("reset", None, Asked::Reset(None)),
        Cmd::Reset(Seed::Null) => ("reset", Some(("seed", -1)), Asked::Reset(None)),
        Cmd::Reset(Seed::Value(s)) => {
            ("reset", Some(("seed", (*s).into())), Asked::Reset(Some(*s)))
        }
        Cmd::Step(i) => {
            let a = i.index(m as usize + 2) as i64 + 1;
            ("step", Some(("action", a.into())), Asked::Step(a))
        }
        Cmd::ValidActions => ("valid_actions", None, Asked::ValidActions),
        Cmd::Render => ("render", None, Asked::Render),
    };
    let seed = matches!(l.cmd, Cmd::Reset(_));
    let cmd_text = format!("\"{}\"", escape_first(name, l.form.escaped));
    let mut fields = vec![("cmd".to_string(), cmd_text)];
    let arg_text = |v: i128| {
        if seed && v < 0 {
            "null".to_string()
        } else {
            spell(v, l.spelling)
        }
    };
    if let Some((key, v)) = arg {
        fields.push((key.to_string(), arg_text(v)));
    }
    let mut expect = Expect::Answer;
    let has_arg = matches!(l.cmd, Cmd::Reset(Seed::Value(_)) | Cmd::Step(_));
    let is_step = matches!(l.cmd, Cmd::Step(_));
    match &l.breach {
        None => {}
        Some(ServeBreach::UnknownCmd(k)) => {
            fields[0].1 = format!("\"{}\"", UNKNOWN_CMDS[*k]);
            expect = Expect::Error(Some("unknown cmd"));
        }
        Some(ServeBreach::CmdNotString(k)) => {
            fields[0].1 = NOT_STRINGS[*k].to_string();
            expect = Expect::Error(Some("must be a string"));
        }
        Some(ServeBreach::MissingCmd) => {
            fields.remove(0);
            expect = Expect::Error(Some("missing field \"cmd\""));
        }
        Some(ServeBreach::DuplicateCmd) => {
            fields.push(fields[0].clone());
            expect = Expect::Error(Some("duplicate field"));
        }
        Some(ServeBreach::BadArg(b)) if has_arg => {
            let v = arg.unwrap().1;
            fields[1].1 = bad_text(v, *b, seed);
            expect = Expect::Error(None);
        }
        Some(ServeBreach::ActionZero) if is_step => {
            fields[1].1 = spell(0, l.spelling);
            expect = Expect::Error(Some("out of range"));
        }
        Some(ServeBreach::ActionOver) if is_step => {
            fields[1].1 = spell((m + 3).into(), l.spelling);
            expect = Expect::Error(Some("out of range"));
        }
        Some(ServeBreach::ActionNegative) if is_step => {
            fields[1].1 = spell(-1, l.spelling);
            expect = Expect::Error(Some("out of range"));
        }
        Some(ServeBreach::MissingAction) if is_step => {
            fields.remove(1);
            expect = Expect::Error(Some("missing field \"action\""));
        }
        Some(ServeBreach::DuplicateArg) if has_arg => {
            fields.push(fields[1].clone());
            expect = Expect::Error(Some("duplicate field"));
        }
        // A breach that does not apply to this command leaves the line well-formed.
        Some(_) => {}
    }
    let (line, end) = render(&fields, &l.form);
    let (line, wreck) = wrecked(line, end, &l.form);
    if let Some(w) = wreck {
        expect = w;
    }
    (line, expect, asked)
}

/// The session as the lesson's rules say it should be, stepped by the pure functions.
struct Model {
    n: usize,
    m: i64,
    kind: RewardKind,
    max_steps: u32,
    started: bool,
    state: Vec<i64>,
    elapsed: u32,
    starts: HashMap<u64, Vec<i64>>,
}

impl Model {
    /// A start the lesson's reset can draw: the arm empty on 1..M; objects on distinct
    /// locations other than the arm's; distinct targets, each off its object's start.
    fn check_start(&self, v: &[i64]) -> Result<(), String> {
        let (n, m) = (self.n, self.m);
        let ok = v.len() == 2 + 2 * n
            && (1..=m).contains(&v[0])
            && v[1] == 0
            && (0..n).all(|i| {
                let (p, t) = (v[2 + i], v[2 + n + i]);
                (1..=m).contains(&p)
                    && (1..=m).contains(&t)
                    && p != v[0]
                    && t != p
                    && (0..i).all(|j| v[2 + j] != p && v[2 + n + j] != t)
            });
        if ok {
            Ok(())
        } else {
            Err(format!("{v:?} is not a start of the lesson's reset"))
        }
    }

    fn step_oracle(&self, a: i64) -> (Vec<i64>, f64, bool, bool) {
        let s = state_of(self.n, &self.state);
        let action = Action::from_index(a as usize - 1);
        let next = pick_place::transition(&s, action);
        let done = pick_place::is_done(&next);
        let truncated = !done && self.elapsed + 1 >= self.max_steps;
        (
            vec_of(self.n, &next),
            reward_of(self.kind, &s, action, &next),
            done,
            truncated,
        )
    }

    /// The actions that change the state (the protocol's `valid_actions`), by the transition.
    fn valid_actions(&self) -> Vec<i64> {
        let s = state_of(self.n, &self.state);
        (1..=self.m + 2)
            .filter(|&a| pick_place::transition(&s, Action::from_index(a as usize - 1)) != s)
            .collect()
    }

    fn check_render(&self, frame: &str) -> Result<(), String> {
        let status = match self.state[1] {
            0 => "Empty".to_string(),
            k => format!("Carrying Object {k}"),
        };
        let placed = (0..self.n)
            .filter(|&i| self.state[2 + i] == self.state[2 + self.n + i])
            .count();
        let line = format!(
            "Arm at Location {} | Status: {status} | On target: {placed}/{}",
            self.state[0], self.n
        );
        if frame.contains(&line) {
            Ok(())
        } else {
            Err(format!("render without {line:?}: {frame:?}"))
        }
    }

    /// Checks a non-error answer to `asked` and moves the model on.
    fn answered(&mut self, asked: &Asked, answer: &str) -> Result<(), String> {
        let wrong = |e: serde_json::Error| format!("{e}: {answer}");
        match asked {
            Asked::Reset(seed) => {
                let got: StartAnswer = serde_json::from_str(answer).map_err(wrong)?;
                self.check_start(&got.state)?;
                if let Some(seed) = seed {
                    let first = self.starts.entry(*seed).or_insert(got.state.clone());
                    if *first != got.state {
                        return Err(format!(
                            "seed {seed} started at {:?}, earlier at {first:?}",
                            got.state
                        ));
                    }
                }
                self.started = true;
                self.state = got.state;
                self.elapsed = 0;
            }
            Asked::Step(a) => {
                let got: StepAnswer = serde_json::from_str(answer).map_err(wrong)?;
                let (next, reward, done, truncated) = self.step_oracle(*a);
                if got.state != next
                    || reward_bits(got.reward)? != reward.to_bits()
                    || got.terminated != done
                    || got.truncated != truncated
                {
                    return Err(format!(
                        "{answer} for action {a} from {:?} (step {}): expected {next:?} \
                         {reward:?} {done} {truncated}",
                        self.state,
                        self.elapsed + 1
                    ));
                }
                self.state = next;
                self.elapsed = self.elapsed.saturating_add(1);
            }
            Asked::ValidActions => {
                let got: ValidAnswer = serde_json::from_str(answer).map_err(wrong)?;
                if got.valid_actions != self.valid_actions() {
                    return Err(format!(
                        "{answer}: expected {:?} in {:?}",
                        self.valid_actions(),
                        self.state
                    ));
                }
            }
            Asked::Render => {
                let got: RenderAnswer = serde_json::from_str(answer).map_err(wrong)?;
                self.check_render(&got.render)?;
            }
        }
        Ok(())
    }

    /// An answer to a mutated line that the protocol accepted: which request it answers is
    /// unknown, so it must be the answer to one of them (a start, a step by some action, the
    /// valid actions or the frame of the current state).
    fn answered_mutant(&mut self, answer: &str) -> Result<(), String> {
        if answer.starts_with(r#"{"state""#) && !answer.contains("\"reward\"") {
            return self.answered(&Asked::Reset(None), answer);
        }
        if answer.starts_with(r#"{"state""#) {
            let got: StepAnswer =
                serde_json::from_str(answer).map_err(|e| format!("{e}: {answer}"))?;
            let bits = reward_bits(got.reward)?;
            let action = (1..=self.m + 2).find(|&a| {
                let (next, reward, done, truncated) = self.step_oracle(a);
                next == got.state
                    && reward.to_bits() == bits
                    && done == got.terminated
                    && truncated == got.truncated
            });
            return match action {
                Some(a) => self.answered(&Asked::Step(a), answer),
                None => Err(format!("{answer} is no step from {:?}", self.state)),
            };
        }
        if answer.starts_with(r#"{"valid_actions""#) {
            return self.answered(&Asked::ValidActions, answer);
        }
        self.answered(&Asked::Render, answer)
    }
}

/// Checks the answer to a serve line; `asked` is what a well-formed line asks.
fn check_serve(
    model: &mut Model,
    expect: &Expect,
    asked: &Asked,
    answer: &str,
) -> Result<Outcome, Failure> {
    let error = parse_answer(answer)?;
    let before_reset = !model.started && !matches!(asked, Asked::Reset(_));
    match (expect, error) {
        (Expect::Skip, _) => Err(Failure::Wrong(format!(
            "an answer to a blank line: {answer}"
        ))),
        (Expect::Error(needle), Some(e)) => match needle {
            // Before the first reset a step may be refused for that reason first.
            Some(needle)
                if !(e.contains(needle) || before_reset && e.contains("no episode yet")) =>
            {
                Err(Failure::Wrong(format!(
                    "error without {needle:?}: {answer}"
                )))
            }
            _ => Ok(Outcome::CleanError),
        },
        (Expect::Error(_), None) => Err(Failure::Silent(answer.to_string())),
        (Expect::Any, Some(_)) => Ok(Outcome::MutantRefused),
        (Expect::Any, None) => {
            if !model.started && !answer.starts_with(r#"{"state""#) {
                return Err(Failure::Wrong(format!(
                    "an answer before any reset: {answer}"
                )));
            }
            model
                .answered_mutant(answer)
                .map(|_| Outcome::MutantAccepted)
                .map_err(Failure::Wrong)
        }
        (Expect::Answer, Some(e)) if before_reset => {
            if e.contains("no episode yet") {
                Ok(Outcome::CleanError)
            } else {
                Err(Failure::Wrong(format!(
                    "before reset, not \"no episode yet\": {e}"
                )))
            }
        }
        (Expect::Answer, None) if before_reset => Err(Failure::Silent(format!(
            "answered before any reset: {answer}"
        ))),
        (Expect::Answer, Some(e)) => Err(Failure::Wrong(format!("refused a good line: {e}"))),
        (Expect::Answer, None) => model
            .answered(asked, answer)
            .map(|_| Outcome::Correct)
            .map_err(Failure::Wrong),
    }
}

// ---------------------------------------------------------------------------------------------
// Cases, drivers and the tally.

#[derive(Clone, Debug)]
struct TransitionCase {
    sparse: bool,
    lines: Vec<TransitionLine>,
}

fn transition_case(lines: impl Into<SizeRange>) -> impl Strategy<Value = TransitionCase> {
    (any::<bool>(), vec(transition_line(), lines))
        .prop_map(|(sparse, lines)| TransitionCase { sparse, lines })
}

#[derive(Clone, Debug)]
struct ServeCase {
    n: i64,
    m: i64,
    sparse: bool,
    max_steps: Option<u32>,
    lines: Vec<ServeLine>,
}

fn serve_case(lines: impl Into<SizeRange>) -> impl Strategy<Value = ServeCase> {
    (
        task(),
        any::<bool>(),
        prop::option::of(1u32..6),
        vec(serve_line(), lines),
    )
        .prop_map(|((n, m), sparse, max_steps, lines)| ServeCase {
            n,
            m,
            sparse,
            max_steps,
            lines,
        })
}

fn kind(sparse: bool) -> RewardKind {
    if sparse {
        RewardKind::Sparse
    } else {
        RewardKind::Shaped
    }
}

/// A batch of lines, one per request, each ending in a newline.
fn batch(lines: &[Vec<u8>]) -> Vec<u8> {
    let mut input = Vec::with_capacity(lines.iter().map(|l| l.len() + 1).sum());
    for l in lines {
        input.extend(l);
        input.push(b'\n');
    }
    input
}

fn split_answers(output: &[u8]) -> Vec<String> {
    output
        .split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
        .map(|l| String::from_utf8_lossy(l).into_owned())
        .collect()
}

/// Counts over many lines; the last four kinds of failure must stay at zero.
#[derive(Debug, Default)]
struct Tally {
    lines: usize,
    skipped: usize,
    correct: usize,
    clean_errors: usize,
    mutants_accepted: usize,
    mutants_refused: usize,
    panics: usize,
    hangs: usize,
    wrong: usize,
    silent: usize,
    examples: Vec<String>,
}

impl Tally {
    fn failed(&mut self, what: String) {
        if self.examples.len() < 5 {
            self.examples.push(what);
        }
    }

    fn record(&mut self, line: &[u8], result: Result<Outcome, Failure>) {
        match result {
            Ok(Outcome::Correct) => self.correct += 1,
            Ok(Outcome::CleanError) => self.clean_errors += 1,
            Ok(Outcome::MutantAccepted) => self.mutants_accepted += 1,
            Ok(Outcome::MutantRefused) => self.mutants_refused += 1,
            Err(f) => {
                let line: String = String::from_utf8_lossy(line).chars().take(200).collect();
                match f {
                    Failure::Wrong(e) => {
                        self.wrong += 1;
                        self.failed(format!("wrong answer to {line:?}: {e}"));
                    }
                    Failure::Silent(e) => {
                        self.silent += 1;
                        self.failed(format!("silent acceptance of {line:?}: {e}"));
                    }
                }
            }
        }
    }

    fn clean(&self) -> bool {
        self.panics == 0 && self.hangs == 0 && self.wrong == 0 && self.silent == 0
    }

    fn add(&mut self, o: Tally) {
        self.lines += o.lines;
        self.skipped += o.skipped;
        self.correct += o.correct;
        self.clean_errors += o.clean_errors;
        self.mutants_accepted += o.mutants_accepted;
        self.mutants_refused += o.mutants_refused;
        self.panics += o.panics;
        self.hangs += o.hangs;
        self.wrong += o.wrong;
        self.silent += o.silent;
        for e in o.examples {
            self.failed(e);
        }
    }

    fn report(&self, title: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{title}: {} lines tried: {} correct answers, {} clean errors, {} blank lines \
             skipped, {} mutants accepted and checked, {} mutants refused; panics {}, hangs {}, \
             wrong answers {}, silent acceptances {}",
            self.lines,
            self.correct,
            self.clean_errors,
            self.skipped,
            self.mutants_accepted,
            self.mutants_refused,
            self.panics,
            self.hangs,
            self.wrong,
            self.silent
        );
        for e in &self.examples {
            let _ = writeln!(s, "  {e}");
        }
        s
    }
}

/// Walks the lines with their expectations against the answers, in order.
fn tally<T>(
    lines: &[Vec<u8>],
    expects: &[Expect],
    items: &[T],
    answers: &[String],
    mut check: impl FnMut(&T, &Expect, &str) -> Result<Outcome, Failure>,
) -> Tally {
    let mut t = Tally {
        lines: lines.len(),
        ..Tally::default()
    };
    let mut answers = answers.iter();
    for ((line, expect), item) in lines.iter().zip(expects).zip(items) {
        if *expect == Expect::Skip {
            t.skipped += 1;
            continue;
        }
        match answers.next() {
            Some(a) => t.record(line, check(item, expect, a)),
            None => {
                t.wrong += 1;
                let line: String = String::from_utf8_lossy(line).chars().take(200).collect();
                t.failed(format!("no answer to {line:?}"));
            }
        }
    }
    let extra = answers.count();
    if extra > 0 {
        t.wrong += extra;
        t.failed(format!("{extra} answers too many"));
    }
    t
}

/// Where the lines are answered: in this process through `serve_lines`, or by the binary.
#[derive(Clone, Copy)]
enum Driver {
    InProcess,
    Binary,
}

/// Answers `input` in-process: (answers, panicked).
fn run_in_process(input: &[u8], mut answer: impl FnMut(&str) -> String) -> (Vec<String>, bool) {
    let mut out = Vec::new();
    let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        protocol::serve_lines(input, &mut out, &mut answer)
    }));
    let panicked = !matches!(ran, Ok(Ok(())));
    (split_answers(&out), panicked)
}

/// Pipes `input` through `pickplace <args>`: (answers, panicked, hung). A writer thread feeds
/// stdin while answers are read with a timeout each.
fn run_binary(args: &[String], input: Vec<u8>) -> (Vec<String>, bool, bool) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let mut stdin = child.stdin.take().unwrap();
    let writer = thread::spawn(move || {
        // A broken pipe (the process died) shows as a panic or hang below.
        let _ = stdin.write_all(&input);
    });
    let stdout = child.stdout.take().unwrap();
    let (send, recv) = mpsc::channel();
    thread::spawn(move || {
        let mut r = BufReader::new(stdout);
        let mut line = Vec::new();
        while r.read_until(b'\n', &mut line).unwrap_or(0) > 0 {
            if send.send(std::mem::take(&mut line)).is_err() {
                break;
            }
        }
    });
    let mut output = Vec::new();
    let mut hung = false;
    loop {
        match recv.recv_timeout(ANSWER_TIMEOUT) {
            Ok(line) => output.extend(line),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                hung = true;
                let _ = child.kill();
                break;
            }
        }
    }
    let _ = writer.join();
    let mut stderr = String::new();
    let _ = child.stderr.take().unwrap().read_to_string(&mut stderr);
    let status = child.wait().unwrap();
    let panicked = !hung && (!status.success() || stderr.contains("panicked"));
    (split_answers(&output), panicked, hung)
}

fn run_transition(case: &TransitionCase, driver: Driver) -> Tally {
    let (lines, expects): (Vec<Vec<u8>>, Vec<Expect>) =
        case.lines.iter().map(write_transition).unzip();
    let reward = kind(case.sparse);
    let input = batch(&lines);
    let (answers, panicked, hung) = match driver {
        Driver::InProcess => {
            let (a, p) = run_in_process(&input, |l| protocol::transition_line(l, reward));
            (a, p, false)
        }
        Driver::Binary => {
            let args = ["env", "transition", "--reward", &reward.to_string()];
            run_binary(&args.map(String::from), input)
        }
    };
    let mut t = tally(&lines, &expects, &case.lines, &answers, |l, e, a| {
        check_transition(l, e, reward, a)
    });
    t.panics += usize::from(panicked);
    t.hangs += usize::from(hung);
    if panicked || hung {
        t.failed(format!("panicked {panicked}, hung {hung}"));
    }
    t
}

fn run_serve(case: &ServeCase, driver: Driver) -> Tally {
    let mut lines = Vec::new();
    let mut expects = Vec::new();
    let mut asked = Vec::new();
    for l in &case.lines {
        let (line, expect, a) = write_serve(l, case.m);
        lines.push(line);
        expects.push(expect);
        asked.push(a);
    }
    let reward = kind(case.sparse);
    let input = batch(&lines);
    let (answers, panicked, hung) = match driver {
        Driver::InProcess => {
            let task = Task::new(case.n as usize, case.m as usize).unwrap();
            let mut session = Session::new(task, reward, case.max_steps);
            let (a, p) = run_in_process(&input, |l| session.handle(l));
            (a, p, false)
        }
        Driver::Binary => {
            let mut args: Vec<String> = [
                "env",
                "serve",
                "--objects",
                &case.n.to_string(),
                "--locations",
                &case.m.to_string(),
                "--reward",
                &reward.to_string(),
            ]
            .map(String::from)
            .to_vec();
            if let Some(t) = case.max_steps {
                args.extend(["--max-steps".to_string(), t.to_string()]);
            }
            run_binary(&args, input)
        }
    };
    let mut model = Model {
        n: case.n as usize,
        m: case.m,
        kind: reward,
        max_steps: case.max_steps.unwrap_or(u32::MAX),
        started: false,
        state: Vec::new(),
        elapsed: 0,
        starts: HashMap::new(),
    };
    let mut t = tally(&lines, &expects, &asked, &answers, |a, e, ans| {
        check_serve(&mut model, e, a, ans)
    });
    t.panics += usize::from(panicked);
    t.hangs += usize::from(hung);
    if panicked || hung {
        t.failed(format!("panicked {panicked}, hung {hung}"));
    }
    t
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn every_transition_line_gets_one_right_answer(case in transition_case(1..40)) {
        let t = run_transition(&case, Driver::InProcess);
        prop_assert!(t.clean(), "{}", t.report("transition"));
    }

    #[test]
    fn every_serve_line_gets_one_right_answer(case in serve_case(1..60)) {
        let t = run_serve(&case, Driver::InProcess);
        prop_assert!(t.clean(), "{}", t.report("serve"));
    }
}

/// A runner with a fixed seed, for the batches generated outside `proptest!`.
fn runner(seed: u8) -> TestRunner {
    TestRunner::new_with_rng(
        Config::default(),
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

#[test]
fn a_random_batch_through_the_binary_gets_right_answers() {
    let mut r = runner(1);
    let t = run_transition(
        &transition_case(2000).new_tree(&mut r).unwrap().current(),
        Driver::Binary,
    );
    assert!(t.clean(), "{}", t.report("transition"));
    assert!(t.correct > 500 && t.clean_errors > 500, "{t:?}");
    let t = run_serve(
        &serve_case(2000).new_tree(&mut r).unwrap().current(),
        Driver::Binary,
    );
    assert!(t.clean(), "{}", t.report("serve"));
    assert!(t.correct > 500 && t.clean_errors > 200, "{t:?}");
}

/// The long mode (see the module doc): `PICKPLACE_ROBUSTNESS_LINES` lines per mode (default
/// 10^6) through the binary, in sessions of 10,000 lines.
#[test]
#[ignore = "long: run by hand with --ignored"]
fn long_run_through_the_binary() {
    let per_mode: usize = std::env::var("PICKPLACE_ROBUSTNESS_LINES")
        .ok()
        .map(|s| s.parse().expect("PICKPLACE_ROBUSTNESS_LINES is a count"))
        .unwrap_or(1_000_000);
    const CHUNK: usize = 10_000;
    let start = Instant::now();
    let mut r = runner(2);
    let mut total = Tally::default();
    let mut reports = Vec::new();
    for mode in ["transition", "serve"] {
        let mut t = Tally::default();
        while t.lines < per_mode {
            let n = CHUNK.min(per_mode - t.lines);
            t.add(if mode == "transition" {
                run_transition(
                    &transition_case(n).new_tree(&mut r).unwrap().current(),
                    Driver::Binary,
                )
            } else {
                run_serve(
                    &serve_case(n).new_tree(&mut r).unwrap().current(),
                    Driver::Binary,
                )
            });
        }
        reports.push(t.report(mode));
        total.add(t);
    }
    for rep in &reports {
        println!("{rep}");
    }
    println!("{}", total.report("total"));
    println!("in {:.1} s", start.elapsed().as_secs_f64());
    assert!(total.clean(), "{}", total.report("total"));
}
