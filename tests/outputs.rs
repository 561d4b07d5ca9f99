//! Pinned outputs of the experiment and evaluation commands: `results.md` and `results.json` of
//! a small `experiment seeds`, an `experiment ablation` and a one-kind `experiment robustness`
//! grid, and `eval --json` of agents and planners with and without noise, compared byte for
//! byte with `tests/fixtures/outputs/` after masking what depends on the clock (wall times,
//! µs per decision).
//!
//! How the expected files were derived: by running this test with `PICKPLACE_BLESS=1` on the
//! code as it stood before the experiment logic moved from the binary into the library
//! (commit 878142c, on this project's 2-core AVX-512 machine), so the move is held to them.
//! Floating-point results depend on the CPU's SIMD kernels: on a CPU with other features than
//! the fixtures' the test only checks that the commands succeed and says so.

mod common;

use std::fs;
use std::path::Path;

use common::{cpu_features, pickplace_ok_in, scratch};

/// The CPU features the fixtures were recorded on.
const FIXTURE_CPU: &str = "avx512f+avx2+fma";

/// What a masked value reads as.
const MASK: &str = "<time>";

/// JSON fields that are clock readings.
const TIMED_KEYS: &[&str] = &[
    "wall_seconds",
    "mean_training_seconds",
    "us_per_decision",
    "update_seconds",
    "mean_update_us",
    "env_steps_per_second",
    "wall_over_update_time",
];

/// JSON text with its clock readings masked in place, every other byte kept: the value of a
/// [`TIMED_KEYS`] field, and the figures (`mean`, `iqm`, `iqm_interval`, `min`, `max`) of an
/// object whose `metric` names a wall time, read `"<time>"`.
fn masked_json(text: &str) -> String {
    serde_json::from_str::<serde_json::Value>(text).expect("JSON");
    let bytes = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    // Per open object: does its `metric` name a wall time?
    let mut objects: Vec<bool> = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        match c {
            b'"' => {
                let end = string_end(bytes, i);
                let key = &text[i + 1..end - 1];
                out.push_str(&text[i..end]);
                i = end;
                let colon = skip_space(bytes, i);
                if bytes.get(colon) == Some(&b':') {
                    let start = skip_space(bytes, colon + 1);
                    let value_end = value_end(bytes, start);
                    let timed_metric = objects.last().copied().unwrap_or(false);
                    let figure = ["mean", "iqm", "iqm_interval", "min", "max"].contains(&key);
                    out.push_str(&text[i..start]);
                    if TIMED_KEYS.contains(&key) || (timed_metric && figure) {
                        out.push_str(&format!("\"{MASK}\""));
                        i = value_end;
                    } else {
                        i = start;
                    }
                }
            }
            b'{' => {
                objects.push(names_a_wall_time(&text[i..value_end(bytes, i)]));
                out.push('{');
                i += 1;
            }
            b'}' => {
                objects.pop();
                out.push('}');
                i += 1;
            }
            _ => {
                let ch = text[i..].chars().next().unwrap();
                out.push(ch);
                i += ch.len_utf8();
            }
        }
    }
    if !out.ends_with('\n') {
        out.push('\n');
    }
    out
}

/// Whether the JSON object `object` (its whole text) has a `metric` naming a wall time.
fn names_a_wall_time(object: &str) -> bool {
    object.split("\"metric\"").skip(1).any(|after| {
        let value = after.trim_start().trim_start_matches(':').trim_start();
        value.starts_with('"')
            && value[1..]
                .split('"')
                .next()
                .unwrap_or("")
                .contains("wall time")
    })
}

/// The index just past the JSON string starting at `bytes[start]` (a `"`).
fn string_end(bytes: &[u8], start: usize) -> usize {
    let mut i = start + 1;
    while bytes[i] != b'"' {
        i += if bytes[i] == b'\\' { 2 } else { 1 };
    }
    i + 1
}

fn skip_space(bytes: &[u8], mut i: usize) -> usize {
    while i < bytes.len() && bytes[i].is_ascii_whitespace() {
        i += 1;
    }
    i
}

/// The index just past the JSON value starting at `bytes[start]`.
fn value_end(bytes: &[u8], start: usize) -> usize {
    match bytes[start] {
        b'"' => string_end(bytes, start),
        b'{' | b'[' => {
            let mut depth = 0;
            let mut i = start;
            loop {
                match bytes[i] {
                    b'"' => {
                        i = string_end(bytes, i);
                        continue;
                    }
                    b'{' | b'[' => depth += 1,
                    b'}' | b']' => {
                        depth -= 1;
                        if depth == 0 {
                            return i + 1;
                        }
                    }
                    _ => {}
                }
                i += 1;
            }
        }
        _ => {
            let mut i = start;
            while i < bytes.len() && !matches!(bytes[i], b',' | b'}' | b']') {
                i += 1;
            }
            while bytes[i - 1].is_ascii_whitespace() {
                i -= 1;
            }
            i
        }
    }
}

/// Markdown with its clock readings masked: table columns headed "wall …" or "µs …", table
/// rows led by "wall time", every cell of a table under a "µs per decision" heading, and the
/// "wall time X s" of running text.
fn masked_markdown(text: &str) -> String {
    let mut out = Vec::new();
    let mut timed_columns: Vec<usize> = Vec::new();
    let mut in_table = false;
    let mut timed_section = false;
    for line in text.lines() {
        if line.starts_with('#') {
            timed_section = line.contains("µs per decision");
        }
        if !line.starts_with('|') {
            in_table = false;
            out.push(mask_running_text(line));
            continue;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        if !in_table {
            in_table = true;
            timed_columns = cells
                .iter()
                .enumerate()
                .filter(|(_, c)| c.contains("wall") || c.contains("µs"))
                .map(|(i, _)| i)
                .collect();
            out.push(line.to_string());
            continue;
        }
        if cells.iter().all(|c| c.chars().all(|ch| ch == '-')) {
            out.push(line.to_string());
            continue;
        }
        let whole_row = timed_section || cells[0].contains("wall time");
        let masked: Vec<String> = cells
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if i > 0 && (whole_row || timed_columns.contains(&i)) {
                    MASK.to_string()
                } else {
                    c.to_string()
                }
            })
            .collect();
        out.push(format!("| {} |", masked.join(" | ")));
    }
    out.join("\n") + "\n"
}

/// "… wall time 0.12 s …" → "… wall time <time> s …".
fn mask_running_text(line: &str) -> String {
    let key = "wall time ";
    let mut out = String::new();
    let mut rest = line;
    while let Some(at) = rest.find(key) {
        let (head, tail) = rest.split_at(at + key.len());
        out.push_str(head);
        let digits = tail
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(tail.len());
        if digits > 0 {
            out.push_str(MASK);
        }
        rest = &tail[digits..];
    }
    out.push_str(rest);
    out
}

/// Every pinned output, produced in `dir`: (fixture name, masked text).
fn outputs(dir: &Path) -> Vec<(String, String)> {
    let run = |args: &[&str]| pickplace_ok_in(dir, args);
    run(&[
        "experiment",
        "seeds",
        "--preset",
        "lesson-1obj-dqn",
        "--seeds",
        "0-1",
        "--out",
        "seeds",
    ]);
    run(&[
        "experiment",
        "ablation",
        "--preset",
        "lesson-1obj-dqn",
        "--seeds",
        "0-1",
        "--variant",
        "base",
        "--variant",
        "lr:agent.optimizer.learn_rate=1e-3",
        "--out",
        "ablation",
    ]);
    run(&[
        "experiment",
        "robustness",
        "--seeds",
        "1",
        "--tasks",
        "1,3",
        "--kinds",
        "grasp",
        "--levels",
        "0.1",
        "--episodes",
        "100",
        "--out",
        "robustness",
    ]);
    let mut pinned = Vec::new();
    for exp in ["seeds", "ablation", "robustness"] {
        let md = fs::read_to_string(dir.join(exp).join("results.md")).unwrap();
        let json = fs::read_to_string(dir.join(exp).join("results.json")).unwrap();
        pinned.push((format!("{exp}.results.md"), masked_markdown(&md)));
        pinned.push((format!("{exp}.results.json"), masked_json(&json)));
    }
    let noisy_agent = "robustness/1x3/grasp-0.1/seed-0";
    let evals: [(&str, &[&str]); 6] = [
        (
            "eval-agent-noisy",
            &[
                "eval",
                "--agent",
                noisy_agent,
                "--episodes",
                "100",
                "--json",
            ],
        ),
        (
            "eval-agent-noise-none",
            &[
                "eval",
                "--agent",
                noisy_agent,
                "--noise",
                "none",
                "--episodes",
                "100",
                "--json",
            ],
        ),
        (
            "eval-agent-all-starts",
            &[
                "eval",
                "--agent",
                "seeds/seed-1",
                "--all-starts",
                "--json",
                "--per-start",
            ],
        ),
        (
            "eval-planner",
            &[
                "eval",
                "--planner",
                "--objects",
                "2",
                "--locations",
                "6",
                "--episodes",
                "100",
                "--json",
            ],
        ),
        (
            "eval-replan-push",
            &[
                "eval",
                "--policy",
                "replan",
                "--objects",
                "2",
                "--locations",
                "6",
                "--noise",
                "push=0.3",
                "--max-steps",
                "30",
                "--episodes",
                "100",
                "--json",
            ],
        ),
        (
            "eval-optimal-exact",
            &[
                "eval",
                "--policy",
                "optimal",
                "--objects",
                "1",
                "--locations",
                "3",
                "--noise",
                "grasp=0.1,slip=0.05",
                "--all-starts",
                "--json",
            ],
        ),
    ];
    for (name, args) in evals {
        pinned.push((format!("{name}.json"), masked_json(&run(args))));
    }
    pinned
}

#[test]
fn experiment_and_eval_outputs_match_their_fixtures() {
    let dir = scratch("outputs", "pinned");
    let got = outputs(&dir);
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/outputs");
    if std::env::var_os("PICKPLACE_BLESS").is_some() {
        for (name, text) in &got {
            fs::write(fixtures.join(name), text).unwrap();
        }
        println!("wrote {} fixtures into {}", got.len(), fixtures.display());
    } else if cpu_features() != FIXTURE_CPU {
        println!(
            "no fixtures for CPU features {:?} (recorded on {FIXTURE_CPU}): the commands ran, \
             their figures are not compared",
            cpu_features()
        );
    } else {
        for (name, text) in &got {
            let want = fs::read_to_string(fixtures.join(name))
                .unwrap_or_else(|e| panic!("fixture {name}: {e}"));
            assert!(
                *text == want,
                "{name} differs from tests/fixtures/outputs/{name}:\n--- got ---\n{text}\n--- \
                 want ---\n{want}"
            );
        }
    }
    fs::remove_dir_all(dir).unwrap();
}
