//! Robustness campaigns over configs and checkpoint bytes.
//!
//! **Configs.** A preset's resolved config, mutated 1 to 3 times (a value replaced by a hostile
//! one of its own kind or another, a field deleted, a known field added, an unknown field added,
//! a byte, a line or the tail of the text changed), is read in-process (`TrainConfig::from_toml`,
//! what `train --config` does) and run through the built binary with a capped episode count and
//! a watchdog. Outcomes: finished (exit 0, a complete `summary.json`), a clean error (exit 2 with
//! `error:` for a refused config; exit 1 with `error:` for a run that failed, e.g. diverged), a
//! panic, a hang (the watchdog fired), a crash (killed by a signal), a disagreement (the binary
//! and the library judge the config differently) and a silent acceptance (a config the
//! mutation made invalid by the written bounds — an unknown field, a value of the wrong type,
//! NaN, a count or size beyond its bound, a probability outside 0..1, a learn rate that is not
//! a normal f32, a plain name that is not one — accepted). All but the first two must be 0.
//!
//! **Checkpoints.** Agent checkpoints (`agent.safetensors`) and training states
//! (`training-state.bin`) of several configs are corrupted: bit flips, bytes overwritten,
//! truncations, bytes appended, edits of the metadata's numbers and text. Each must be refused
//! with an error, or load to exactly what was saved (a change without meaning, e.g. JSON
//! whitespace of the safetensors header); a load of changed content is a silent acceptance, a
//! panic or a load slower than the watchdog a failure.
//!
//! The bounded property tests run in `cargo test`; the long campaigns by hand:
//!
//! ```text
//! cargo test --release --test robustness -- --ignored --nocapture
//! PICKPLACE_ROBUSTNESS_CONFIGS=20000 PICKPLACE_ROBUSTNESS_CHECKPOINTS=50000 cargo test --release --test robustness -- --ignored --nocapture
//! ```

mod common;

use std::collections::BTreeMap;
use std::fs;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pickplace_rl::config::TrainConfig;
use pickplace_rl::run::{Agent, RunState, STATE_FILE};
use pickplace_rl::seed::{self, Stream};
use pickplace_rl::session::{self, RunOptions};
use proptest::prelude::*;
use toml::{Table, Value};

/// Episodes every mutated config is run for.
const EPISODES_CAP: &str = "2";
/// How long one accepted config may run before it counts as a hang.
const WATCHDOG: Duration = Duration::from_secs(120);
/// How long one checkpoint load may take before it counts as a hang.
const LOAD_WATCHDOG: Duration = Duration::from_secs(10);

const PRESETS: &[&str] = &[
    "fast-1obj",
    "fast-2obj",
    "lesson-1obj-dqn",
    "lesson-1obj-her",
    "bit-flip-her",
];

fn tmp(name: &str) -> PathBuf {
    common::scratch("robustness", name)
}

fn count_from_env(var: &str, default: usize) -> usize {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

// ---------------------------------------------------------------------------------------------
// Config mutations

/// A mutated config: its text, and why it must be refused (`None`: it may go either way).
struct Mutant {
    text: String,
    must_refuse: Option<String>,
    log: Vec<String>,
}

/// Fields that scale a run's work: their in-range values are drawn small, so that an accepted
/// config runs in well under the watchdog (their bounds are still tried, one past them).
const WORK_FIELDS: &[(&str, i64)] = &[
    ("training.max_steps_per_episode", 1_000_000),
    ("agent.experience_buffer_length", 10_000_000),
    ("agent.mini_batch_size", 65_536),
    ("agent.hindsight.num_goal_samples", 256),
    ("evaluator.num_episodes", 1_000_000),
    ("env.locations", 250),
    ("env.objects", 8),
    ("env.bits", 64),
    ("agent.hidden", 16_384),
    ("evaluator.random_seeds", i64::MAX),
];

/// Fields a base config may lack, with a value to add them with.
fn known_fields() -> Vec<(&'static str, Value)> {
    vec![
        ("env.noise.grasp", Value::Float(0.1)),
        ("env.noise.slip", Value::Float(0.05)),
        ("env.noise.move", Value::Float(0.1)),
        ("env.noise.push", Value::Float(0.02)),
        ("env.noise.sensor", Value::Float(0.05)),
        (
            "env.noise.grasp_at",
            Value::Array(vec![Value::Float(0.1); 3]),
        ),
        ("agent.hindsight.strategy", Value::String("final".into())),
        ("agent.hindsight.num_goal_samples", Value::Integer(2)),
        ("agent.hindsight.keep_carried_goals", Value::Boolean(true)),
        ("evaluator.evaluation_frequency", Value::Integer(1)),
        (
            "training.save_agent_criteria",
            Value::String("episode-count".into()),
        ),
        ("agent.loss", Value::String("huber".into())),
    ]
}

fn leaf_paths(table: &Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Table(t) => leaf_paths(t, &path, out),
            _ => out.push(path),
        }
    }
}

fn table_paths(table: &Table, prefix: &str, out: &mut Vec<String>) {
    out.push(prefix.to_string());
    for (k, v) in table {
        if let Value::Table(t) = v {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            table_paths(t, &path, out);
        }
    }
}

fn get<'a>(table: &'a Table, path: &str) -> Option<&'a Value> {
    let mut parts = path.split('.').peekable();
    let mut t = table;
    while let Some(p) = parts.next() {
        let v = t.get(p)?;
        if parts.peek().is_none() {
            return Some(v);
        }
        t = v.as_table()?;
    }
    None
}

fn set(table: &mut Table, path: &str, value: Option<Value>) {
    let parts: Vec<&str> = path.split('.').collect();
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        t = t
            .entry(p.to_string())
            .or_insert_with(|| Value::Table(Table::new()))
            .as_table_mut()
            .expect("a table on the way");
    }
    match value {
        Some(v) => {
            t.insert(parts[parts.len() - 1].to_string(), v);
        }
        None => {
            t.remove(parts[parts.len() - 1]);
        }
    }
}

fn pick<T: Clone>(rng: &mut seed::Rng, items: &[T]) -> T {
    items[rng.random_range(0..items.len())].clone()
}

/// A hostile value for the field at `path`, whose value is `current`, and whether the value's
/// kind cannot be the field's (so the config must be refused).
fn hostile_value(rng: &mut seed::Rng, path: &str, current: &Value) -> (Value, bool) {
    let work = WORK_FIELDS.iter().find(|(p, _)| *p == path).map(|w| w.1);
    let ints: Vec<i64> = match work {
        Some(bound) => vec![
            0,
            1,
            2,
            3,
            5,
            7,
            13,
            64,
            100,
            -1,
            bound.saturating_add(1),
            1 << 40,
            i64::MAX,
            i64::MIN,
        ],
        None => vec![
            0,
            1,
            2,
            3,
            -1,
            7,
            64,
            1000,
            1 << 31,
            (1 << 32) - 1,
            1 << 53,
            1_000_000_001,
            i64::MAX,
            i64::MIN,
        ],
    };
    let floats = [
        0.0,
        -0.0,
        1e-50,
        1e-45,
        1e-38,
        1.2e-38,
        1e-6,
        1e-3,
        0.02,
        0.5,
        0.99,
        1.0,
        1.000_000_1,
        2.0,
        1e6,
        1e39,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        -1.0,
        -1e-9,
    ];
    let strings = [
        "",
        "bogus",
        "Shaped",
        "shaped",
        "sparse",
        "one-hot",
        "raw",
        "bit-flip",
        "pick-place",
        "future",
        "final",
        "episode",
        "mse",
        "huber",
        "l2norm",
        "global-l2norm",
        "none",
        "success-rate",
        "episode-count",
        "average-reward",
        "evaluation-statistic",
        "mean",
        "median",
        "min",
        "max",
        "../x",
        "a/b",
        ".hidden",
        "x y",
        "run-1",
        "ünï",
    ];
    let as_int = |rng: &mut seed::Rng| Value::Integer(pick(rng, &ints));
    let as_float = |rng: &mut seed::Rng| Value::Float(pick(rng, &floats));
    let as_string = |rng: &mut seed::Rng| Value::String(pick(rng, &strings).to_string());
    // Now and then a value of another kind.
    let other_kind = rng.random_bool(0.15);
    match current {
        Value::Integer(_) if !other_kind => (as_int(rng), false),
        // An integer may stand for a float; anything else of another kind may not.
        Value::Float(_) if !other_kind => {
            if rng.random_bool(0.2) {
                (as_int(rng), false)
            } else {
                (as_float(rng), false)
            }
        }
        Value::String(_) if !other_kind => (as_string(rng), false),
        Value::Boolean(_) if !other_kind => (Value::Boolean(rng.random_bool(0.5)), false),
        Value::Array(items) if !other_kind => {
            let element = items.first().cloned().unwrap_or(Value::Integer(1));
            let len = pick(rng, &[0usize, 1, 2, 3, 6, 16, 17]);
            let elements = (0..len)
                .map(|_| hostile_value(rng, path, &element).0)
                .collect::<Vec<_>>();
            let wrong = elements
                .iter()
                .any(|e| std::mem::discriminant(e) != std::mem::discriminant(&element))
                && !matches!(
                    (&element, elements.first()),
                    (Value::Float(_), Some(Value::Integer(_)))
                );
            (Value::Array(elements), wrong)
        }
        _ => {
            let v = match rng.random_range(0..5) {
                0 => as_int(rng),
                1 => as_float(rng),
                2 => as_string(rng),
                3 => Value::Boolean(true),
                _ => Value::Array(vec![as_int(rng)]),
            };
            let same = std::mem::discriminant(&v) == std::mem::discriminant(current)
                || matches!((current, &v), (Value::Float(_), Value::Integer(_)));
            (v, !same)
        }
    }
}

/// Why the final config breaks a written bound, if it does (checked on the mutated table; a
/// field that is absent keeps its default, which is in bounds).
fn out_of_bounds(t: &Table) -> Option<String> {
    let int = |p: &str| get(t, p).and_then(Value::as_integer);
    let float = |p: &str| match get(t, p) {
        Some(Value::Float(f)) => Some(*f),
        Some(Value::Integer(i)) => Some(*i as f64),
        _ => None,
    };
    let kind = get(t, "env.kind")
        .and_then(Value::as_str)
        .unwrap_or("pick-place");
    let mut bounded: Vec<(&str, i64, i64)> = vec![
        ("training.max_steps_per_episode", 1, 1_000_000),
        ("training.max_episodes", 1, 1_000_000_000),
        ("training.score_averaging_window_length", 1, 1_000_000),
        ("agent.mini_batch_size", 1, 65_536),
        ("agent.experience_buffer_length", 1, 10_000_000),
        ("agent.hindsight.num_goal_samples", 0, 256),
        ("evaluator.num_episodes", 1, 1_000_000),
        ("evaluator.evaluation_frequency", 1, i64::MAX),
        ("seed", 0, i64::MAX),
    ];
    if kind == "pick-place" {
        bounded.push(("env.objects", 1, 8));
        bounded.push(("env.locations", 2, 250));
    } else if kind == "bit-flip" {
        bounded.push(("env.bits", 1, 64));
    }
    for (p, lo, hi) in bounded {
        if let Some(v) = int(p)
            && (v < lo || v > hi)
        {
            return Some(format!("{p} = {v} outside {lo}..={hi}"));
        }
    }
    let batch = int("agent.mini_batch_size").unwrap_or(64);
    if let Some(b) = int("agent.experience_buffer_length")
        && b < batch
    {
        return Some(format!("buffer {b} below the mini-batch {batch}"));
    }
    if kind == "pick-place"
        && let (Some(n), Some(m)) = (int("env.objects"), int("env.locations"))
        && m < n + 1
    {
        return Some(format!("{m} locations for {n} objects"));
    }
    if let Some(Value::Array(h)) = get(t, "agent.hidden") {
        if h.is_empty() || h.len() > 16 {
            return Some(format!("{} hidden layers", h.len()));
        }
        if let Some(w) = h
            .iter()
            .filter_map(Value::as_integer)
            .find(|w| !(1..=16_384).contains(w))
        {
            return Some(format!("hidden width {w}"));
        }
    }
    for p in [
        "agent.epsilon_greedy.epsilon",
        "agent.epsilon_greedy.epsilon_min",
        "agent.discount_factor",
        "env.noise.grasp",
        "env.noise.slip",
        "env.noise.move",
        "env.noise.push",
        "env.noise.sensor",
    ] {
        if let Some(v) = float(p)
            && !(0.0..=1.0).contains(&v)
        {
            return Some(format!("{p} = {v} outside 0..=1"));
        }
    }
    for p in leaf_floats(t) {
        if float(&p).is_some_and(f64::is_nan) {
            return Some(format!("{p} is NaN"));
        }
    }
    if let Some(lr) = float("agent.optimizer.learn_rate")
        && !(lr.is_finite() && (lr as f32).is_normal() && lr > 0.0)
    {
        return Some(format!("learn rate {lr} is not a positive normal f32"));
    }
    if let Some(name) = get(t, "name").and_then(Value::as_str) {
        let plain = !name.is_empty()
            && name.len() <= 100
            && !name.starts_with('.')
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.+".contains(c));
        if !plain {
            return Some(format!("name {name:?} is not plain"));
        }
    }
    None
}

fn leaf_floats(t: &Table) -> Vec<String> {
    let mut paths = Vec::new();
    leaf_paths(t, "", &mut paths);
    paths
        .into_iter()
        .filter(|p| matches!(get(t, p), Some(Value::Float(_))))
        .collect()
}

/// Mutant number `k` of the campaign seeded `seed`.
fn mutant(seed: u64, k: u64) -> Mutant {
    let mut rng = seed::stream(seed.wrapping_add(k), Stream::Policy);
    let preset = pick(&mut rng, PRESETS);
    let base = TrainConfig::preset(preset).unwrap().to_toml();
    let mut table: Table = base.parse().unwrap();
    // Values that make the config invalid whatever else holds, while they stay in place (a
    // later mutation may delete or replace them).
    let mut planted: Vec<(String, Value, String)> = Vec::new();
    let mut log = vec![format!("preset {preset}")];
    let mut text_edit = None;
    for _ in 0..rng.random_range(1..=3) {
        let mut leaves = Vec::new();
        leaf_paths(&table, "", &mut leaves);
        match rng.random_range(0..100) {
            0..60 if !leaves.is_empty() => {
                let path = pick(&mut rng, &leaves);
                let current = get(&table, &path).unwrap().clone();
                let (value, wrong_kind) = hostile_value(&mut rng, &path, &current);
                log.push(format!("{path} = {value}"));
                if wrong_kind {
                    let why = format!("{path} given {value}, of another kind");
                    planted.push((path.clone(), value.clone(), why));
                }
                set(&mut table, &path, Some(value));
            }
            60..70 if !leaves.is_empty() => {
                let path = pick(&mut rng, &leaves);
                log.push(format!("delete {path}"));
                set(&mut table, &path, None);
            }
            70..82 => {
                let (path, value) = pick(&mut rng, &known_fields());
                log.push(format!("add {path} = {value}"));
                set(&mut table, path, Some(value));
            }
            82..90 => {
                let mut tables = Vec::new();
                table_paths(&table, "", &mut tables);
                let at = pick(&mut rng, &tables);
                let path = if at.is_empty() {
                    "bogus_field".to_string()
                } else {
                    format!("{at}.bogus_field")
                };
                log.push(format!("add unknown {path}"));
                let why = format!("unknown field {path}");
                planted.push((path.clone(), Value::Integer(1), why));
                set(&mut table, &path, Some(Value::Integer(1)));
            }
            _ => text_edit = Some(rng.random_range(0..4u32)),
        }
    }
    let mut must_refuse = planted
        .into_iter()
        .find(|(path, value, _)| get(&table, path).map(Value::to_string) == Some(value.to_string()))
        .map(|(_, _, why)| why)
        .or_else(|| out_of_bounds(&table));
    let mut text = toml::to_string(&table).unwrap();
    if let Some(edit) = text_edit {
        // A text edit may make or unmake anything: no expectation.
        must_refuse = None;
        let bytes = text.as_bytes().to_vec();
        let at = rng.random_range(0..bytes.len());
        let edited: Vec<u8> = match edit {
            0 => {
                let mut b = bytes.clone();
                b[at] = pick(&mut rng, b"=[]\"'.,#0123456789-+eE \n\t{}a\\");
                b
            }
            1 => bytes[..at].to_vec(),
            2 => {
                let lines: Vec<&str> = text.lines().collect();
                let drop = rng.random_range(0..lines.len());
                let kept: Vec<&str> = lines
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != drop)
                    .map(|(_, l)| *l)
                    .collect();
                kept.join("\n").into_bytes()
            }
            _ => {
                let lines: Vec<&str> = text.lines().collect();
                let dup = lines[rng.random_range(0..lines.len())];
                format!("{text}{dup}\n").into_bytes()
            }
        };
        log.push(format!("text edit {edit} at {at}"));
        text = String::from_utf8_lossy(&edited).into_owned();
    }
    Mutant {
        text,
        must_refuse,
        log,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum ConfigOutcome {
    Finished,
    Refused,
    FailedCleanly,
    Panic,
    Hang,
    Crash,
    Disagreement,
    SilentAcceptance,
    BadFolder,
}

/// Runs mutant `m` in `dir`: the library's judgement, then the binary under the watchdog.
fn try_config(m: &Mutant, dir: &Path) -> (ConfigOutcome, String) {
    use ConfigOutcome::*;
    let library = catch_unwind(|| TrainConfig::from_toml(&m.text));
    let accepted = match library {
        Err(_) => return (Panic, "TrainConfig::from_toml panicked".into()),
        Ok(r) => r.is_ok(),
    };
    let file = dir.join("cfg.toml");
    fs::write(&file, &m.text).unwrap();
    let out = dir.join("run");
    let _ = fs::remove_dir_all(&out);
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args([
            "train",
            "--config",
            file.to_str().unwrap(),
            "--episodes",
            EPISODES_CAP,
        ])
        .args(["--out", out.to_str().unwrap(), "--quiet", "--holdout", "3"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if started.elapsed() > WATCHDOG {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let stderr = child
        .wait_with_output()
        .map(|o| String::from_utf8_lossy(&o.stderr).into_owned())
        .unwrap_or_default();
    let Some(status) = status else {
        return (Hang, format!("no end after {WATCHDOG:?}"));
    };
    if stderr.contains("panicked") || status.code() == Some(101) {
        return (Panic, stderr);
    }
    let outcome = match status.code() {
        None => Crash,
        Some(0) if !accepted => Disagreement,
        Some(0) if m.must_refuse.is_some() => SilentAcceptance,
        Some(0) => {
            let summary = fs::read_to_string(out.join("summary.json")).unwrap_or_default();
            let ok = serde_json::from_str::<serde_json::Value>(&summary)
                .ok()
                .and_then(|s| s["episodes"].as_u64())
                .is_some_and(|e| (1..=2).contains(&e));
            if ok { Finished } else { BadFolder }
        }
        Some(2) if accepted => Disagreement,
        Some(2) if stderr.starts_with("error: ") => Refused,
        Some(1) if accepted && stderr.contains("error: ") => FailedCleanly,
        _ => Crash,
    };
    let _ = fs::remove_dir_all(&out);
    (outcome, stderr)
}

fn config_campaign(seed: u64, count: usize, workers: usize) -> BTreeMap<ConfigOutcome, usize> {
    let dir = tmp(&format!("configs-{seed}"));
    let next = std::sync::atomic::AtomicU64::new(0);
    let counts = std::sync::Mutex::new(BTreeMap::new());
    std::thread::scope(|s| {
        for w in 0..workers {
            let (dir, next, counts) = (dir.join(w.to_string()), &next, &counts);
            s.spawn(move || {
                fs::create_dir_all(&dir).unwrap();
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if k >= count as u64 {
                        break;
                    }
                    let m = mutant(seed, k);
                    let (outcome, detail) = try_config(&m, &dir);
                    if outcome > ConfigOutcome::FailedCleanly {
                        eprintln!(
                            "config {k}: {outcome:?} ({}) must refuse: {:?}\n{}\n{}",
                            m.log.join("; "),
                            m.must_refuse,
                            m.text,
                            detail
                        );
                    }
                    *counts.lock().unwrap().entry(outcome).or_insert(0) += 1;
                }
            });
        }
    });
    let _ = fs::remove_dir_all(&dir);
    counts.into_inner().unwrap()
}

fn assert_clean(counts: &BTreeMap<ConfigOutcome, usize>) {
    let bad: Vec<_> = counts
        .iter()
        .filter(|(o, _)| **o > ConfigOutcome::FailedCleanly)
        .collect();
    assert!(bad.is_empty(), "failures: {bad:?} of {counts:?}");
}

// ---------------------------------------------------------------------------------------------
// Checkpoint corruptions

/// A good agent checkpoint and training state of each of a few small runs: (agent file bytes,
/// the agent, state bytes, the state, the run's config).
struct Good {
    agent_bytes: Vec<u8>,
    agent: Agent,
    state_bytes: Vec<u8>,
    state: RunState<'static>,
    config: TrainConfig,
}

fn good_checkpoints() -> Vec<Good> {
    let dir = tmp("good");
    let mut out = Vec::new();
    for (i, preset) in ["fast-1obj", "lesson-1obj-her", "bit-flip-her"]
        .iter()
        .enumerate()
    {
        let mut config = TrainConfig::preset(preset).unwrap();
        config.training.max_episodes = 6;
        config.agent.hidden = vec![16, 8];
        config.agent.experience_buffer_length = 300;
        config.agent.mini_batch_size = 16;
        if config.env.kind == pickplace_rl::config::EnvKind::BitFlip {
            config.env.bits = 4;
            config.training.max_steps_per_episode = 4;
        }
        let root = dir.join(i.to_string());
        let options = RunOptions {
            holdout: 0,
            keep_state: true,
            ..RunOptions::new(&root)
        };
        session::run(&config, &options, &mut []).unwrap();
        let agent_file = root.join("agent-final/agent.safetensors");
        out.push(Good {
            agent_bytes: fs::read(&agent_file).unwrap(),
            agent: Agent::load(&agent_file).unwrap(),
            state_bytes: fs::read(root.join(STATE_FILE)).unwrap(),
            state: RunState::read(&root.join(STATE_FILE), &config).unwrap(),
            config,
        });
    }
    let _ = fs::remove_dir_all(&dir);
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum LoadOutcome {
    Refused,
    SameContent,
    Panic,
    Hang,
    SilentAcceptance,
}

/// `bytes` corrupted by one of: bit flips, overwrites, truncation, appended bytes, a digit or a
/// letter changed — of the metadata (`text`: its byte range, an agent's safetensors header) or
/// anywhere.
fn corrupt(bytes: &[u8], text: std::ops::Range<usize>, rng: &mut seed::Rng) -> (Vec<u8>, String) {
    let mut b = bytes.to_vec();
    let at = rng.random_range(0..b.len());
    let text = if rng.random_bool(0.7) {
        text
    } else {
        0..b.len()
    };
    match rng.random_range(0..7) {
        0 => {
            b[at] ^= 1 << rng.random_range(0..8);
            (b, format!("bit flip at {at}"))
        }
        1 => {
            for _ in 0..rng.random_range(2..10) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            (b, "several bit flips".into())
        }
        2 => {
            let v = rng.random();
            b[at] = v;
            (b, format!("byte {at} = {v}"))
        }
        3 => {
            b.truncate(at);
            (b, format!("truncated to {at}"))
        }
        4 => {
            let extra = rng.random_range(1..64);
            b.extend((0..extra).map(|_| rng.random::<u8>()));
            (b, format!("{extra} bytes appended"))
        }
        5 => {
            // A digit of the text (the metadata of an agent) changed.
            let digits: Vec<usize> = text.clone().filter(|&i| b[i].is_ascii_digit()).collect();
            if digits.is_empty() {
                b[at] ^= 0x20;
                return (b, format!("byte {at} case"));
            }
            let i = pick(rng, &digits);
            b[i] = b'0' + (b[i] - b'0' + rng.random_range(1..10)) % 10;
            (b, format!("digit at {i}"))
        }
        _ => {
            // A letter of the text changed (a field name, a config value).
            let letters: Vec<usize> = text
                .clone()
                .filter(|&i| b[i].is_ascii_lowercase())
                .collect();
            if letters.is_empty() {
                b[at] = b[at].wrapping_add(1);
                return (b, format!("byte {at} + 1"));
            }
            let i = pick(rng, &letters);
            b[i] = b'a' + (b[i] - b'a' + rng.random_range(1..26)) % 26;
            (b, format!("letter at {i}"))
        }
    }
}

/// Corruption `k` of the campaign seeded `seed`, loaded from `dir`.
fn try_checkpoint(goods: &[Good], seed: u64, k: u64, dir: &Path) -> (LoadOutcome, String) {
    let mut rng = seed::stream(seed.wrapping_add(k), Stream::Policy);
    let good = &goods[rng.random_range(0..goods.len())];
    let agent = rng.random_bool(0.5);
    let original = if agent {
        &good.agent_bytes
    } else {
        &good.state_bytes
    };
    // An agent's metadata is its safetensors header (an 8-byte length, then JSON).
    let header = if agent {
        8..8 + u64::from_le_bytes(original[..8].try_into().unwrap()) as usize
    } else {
        0..original.len()
    };
    let (bytes, what) = corrupt(original, header, &mut rng);
    let what = format!("{} {what}", if agent { "agent" } else { "state" });
    let path = dir.join(if agent {
        "agent.safetensors"
    } else {
        STATE_FILE
    });
    fs::write(&path, &bytes).unwrap();
    let started = Instant::now();
    let result = catch_unwind(AssertUnwindSafe(|| {
        if agent {
            Agent::load(&path)
                .map(|a| {
                    let mut expected = good.agent.clone();
                    expected.meta.sha256 = a.meta.sha256.clone();
                    a == expected
                })
                .map_err(|e| e.to_string())
        } else {
            RunState::read(&path, &good.config)
                .map(|s| s == good.state)
                .map_err(|e| e.to_string())
        }
    }));
    if started.elapsed() > LOAD_WATCHDOG {
        return (LoadOutcome::Hang, what);
    }
    let outcome = match result {
        Err(_) => LoadOutcome::Panic,
        Ok(Err(_)) => LoadOutcome::Refused,
        Ok(Ok(true)) => LoadOutcome::SameContent,
        Ok(Ok(false)) => LoadOutcome::SilentAcceptance,
    };
    (outcome, what)
}

/// Counts by file (`agent` or `state`) and outcome.
fn checkpoint_campaign(seed: u64, count: usize) -> BTreeMap<(String, LoadOutcome), usize> {
    let goods = good_checkpoints();
    let dir = tmp(&format!("checkpoints-{seed}"));
    let mut counts = BTreeMap::new();
    for k in 0..count as u64 {
        let (outcome, what) = try_checkpoint(&goods, seed, k, &dir);
        if outcome > LoadOutcome::SameContent {
            eprintln!("checkpoint {k}: {outcome:?} ({what})");
        }
        let file = what.split(' ').next().unwrap_or_default().to_string();
        *counts.entry((file, outcome)).or_insert(0) += 1;
    }
    let _ = fs::remove_dir_all(&dir);
    counts
}

// ---------------------------------------------------------------------------------------------
// The bounded campaigns (CI) and the long ones (by hand).

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// A few mutated configs through the library and the binary: each finishes, or is refused
    /// with a clean error; none panics, hangs or is accepted against a written bound.
    #[test]
    fn mutated_configs_finish_or_are_refused_cleanly(seed in any::<u64>()) {
        let dir = tmp(&format!("config-prop-{seed}"));
        let m = mutant(seed, 0);
        let (outcome, detail) = try_config(&m, &dir);
        let _ = fs::remove_dir_all(&dir);
        prop_assert!(
            outcome <= ConfigOutcome::FailedCleanly,
            "{outcome:?} ({}), must refuse: {:?}\n{}\n{detail}",
            m.log.join("; "),
            m.must_refuse,
            m.text
        );
    }
}

/// A planted invalid value that a later mutation deletes no longer makes the config one that
/// must be refused: mutants of the long campaign's stream where a value of the wrong kind is
/// deleted (1952), an unknown field is added then deleted (3962) and a value past its bound is
/// deleted (5003). (The indices move when fields join those the mutations pick from, as
/// `agent.potential_shaping` did: `list_mutants_whose_planted_value_is_undone` finds them.)
#[test]
fn the_expectation_follows_later_mutations() {
    for k in [1952, 3962, 5003] {
        let m = mutant(20_260_101, k);
        assert!(
            m.must_refuse.is_none(),
            "{k}: {:?} {:?}",
            m.log,
            m.must_refuse
        );
        assert!(m.log.len() >= 3, "{k}: {:?}", m.log);
    }
    // And one that stays: the first mutants the campaign flags keep their reason.
    let flagged = (0..200)
        .filter(|&k| mutant(20_260_101, k).must_refuse.is_some())
        .count();
    assert!(flagged > 50, "{flagged}");
}

/// A fixed set of checkpoint corruptions (every kind, both files, every config): each is refused
/// or loads to what was saved.
#[test]
fn corrupted_checkpoints_are_refused_or_unchanged() {
    let counts = checkpoint_campaign(7, 400);
    eprintln!("{counts:?}");
    assert!(
        counts.keys().all(|(_, o)| *o <= LoadOutcome::SameContent),
        "{counts:?}"
    );
    for file in ["agent", "state"] {
        let refused = counts[&(file.to_string(), LoadOutcome::Refused)];
        assert!(refused > 150, "{file}: {counts:?}");
    }
}

/// The long config campaign: `PICKPLACE_ROBUSTNESS_CONFIGS` mutants (default 10,000) on two
/// workers.
#[test]
#[ignore = "long: cargo test --release --test robustness -- --ignored --nocapture"]
fn long_config_campaign() {
    let count = count_from_env("PICKPLACE_ROBUSTNESS_CONFIGS", 10_000);
    let started = Instant::now();
    let counts = config_campaign(20_260_101, count, 2);
    eprintln!(
        "configs: {count} mutants in {:.0} s: {counts:?}",
        started.elapsed().as_secs_f64()
    );
    assert_clean(&counts);
}

/// The long checkpoint campaign: `PICKPLACE_ROBUSTNESS_CHECKPOINTS` corruptions (default 10,000).
#[test]
#[ignore = "long: cargo test --release --test robustness -- --ignored --nocapture"]
fn long_checkpoint_campaign() {
    let count = count_from_env("PICKPLACE_ROBUSTNESS_CHECKPOINTS", 10_000);
    let started = Instant::now();
    let counts = checkpoint_campaign(20_260_102, count);
    eprintln!(
        "checkpoints: {count} corruptions in {:.0} s: {counts:?}",
        started.elapsed().as_secs_f64()
    );
    assert!(
        counts.keys().all(|(_, o)| *o <= LoadOutcome::SameContent),
        "{counts:?}"
    );
}

/// Lists the mutants of the long campaign's stream that plant a value a later mutation deletes
/// (and no text edit): where [`the_expectation_follows_later_mutations`] finds its indices
/// again when the fields the mutations pick from change. By hand: `cargo test --release --test
/// robustness undone -- --ignored --nocapture`.
#[test]
#[ignore]
fn list_mutants_whose_planted_value_is_undone() {
    for k in 0..6000 {
        let m = mutant(20_260_101, k);
        let log = m.log.join("; ");
        if log.contains("text edit") || m.must_refuse.is_some() {
            continue;
        }
        let hit = m.log.iter().enumerate().any(|(i, l)| {
            let path = l.strip_prefix("add unknown ").or_else(|| {
                l.split(" = ")
                    .next()
                    .filter(|_| l.contains(" = ") && !l.starts_with("add "))
            });
            path.is_some_and(|p| m.log[i + 1..].iter().any(|d| d == &format!("delete {p}")))
        });
        if hit {
            println!("{k}: {log}");
        }
    }
}
