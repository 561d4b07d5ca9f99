//! `pickplace export RUN --onnx FILE` through the binary: tiny agents trained by the CLI are
//! exported (the file written atomically, the same bytes every time, its inputs and outputs
//! printed), and bad input is refused with a message naming it — a missing run, a missing
//! folder, a folder for the file, an unsupported kind (exit 2) — while a file that cannot be
//! written exits 1, as the exit-code table says. The files' contents are checked by onnxruntime
//! in python/tests/test_onnx.py and by the reference interpreter in `export`'s unit tests.

mod common;

use std::fs;
use std::path::Path;

use common::{pickplace, pickplace_ok_in, scratch};

/// Trains `args` (a preset or a config, few episodes, no held-out evaluation) into `dir/run`.
fn train(dir: &Path, args: &[&str]) {
    let mut all = vec!["train", "--out", "run", "--holdout", "0"];
    all.extend_from_slice(args);
    pickplace_ok_in(dir, &all);
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn an_agent_is_exported_atomically_and_deterministically() {
    let dir = scratch("export", "atomic");
    train(&dir, &["--preset", "fast-1obj", "--episodes", "20"]);
    // An older file at the path, hard-linked elsewhere: the export replaces the path by a
    // rename, so the link keeps the old bytes (a write in place would change both).
    fs::write(dir.join("agent.onnx"), b"old").unwrap();
    fs::hard_link(dir.join("agent.onnx"), dir.join("old-link")).unwrap();
    let out = pickplace_ok_in(&dir, &["export", "run", "--onnx", "agent.onnx"]);
    assert!(out.starts_with("wrote agent.onnx ("), "{out}");
    assert!(out.contains("ONNX opset 13"), "{out}");
    // fast-1obj: one-hot (1,3) is 12 inputs, M + 2 = 5 actions.
    assert!(
        out.contains("input  observation float32 [batch, 12]")
            && out.contains("output q_values float32 [batch, 5]")
            && out.contains("output action int64 [batch]"),
        "{out}"
    );
    assert_eq!(fs::read(dir.join("old-link")).unwrap(), b"old");
    let first = fs::read(dir.join("agent.onnx")).unwrap();
    assert!(first.len() > 1000);
    let mut names: Vec<String> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["agent.onnx", "old-link", "run"],
        "no temporary file left"
    );
    // Again, from the agent's own folder: the same bytes.
    pickplace_ok_in(&dir, &["export", "run/agent", "--onnx", "agent.onnx"]);
    assert_eq!(fs::read(dir.join("agent.onnx")).unwrap(), first);

    // The state-vector graph for MATLAB: one input, one output.
    let out = pickplace_ok_in(
        &dir,
        &[
            "export",
            "run",
            "--onnx",
            "critic.onnx",
            "--state-vector",
            "--q-only",
        ],
    );
    assert!(out.contains("input  state float32 [batch, 4]"), "{out}");
    assert!(!out.contains("action int64"), "{out}");
    // With a mask input.
    let out = pickplace_ok_in(&dir, &["export", "run", "--onnx", "m.onnx", "--mask"]);
    assert!(out.contains("input  mask float32 [batch, 5]"), "{out}");
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn a_time_aware_agents_state_vector_graph_reads_the_step_index() {
    let dir = scratch("export", "time");
    fs::write(
        dir.join("t.toml"),
        "name = \"t\"\n[env]\nobjects = 1\nlocations = 3\nencoding = \"relational\"\n\
         [agent]\nhidden = [16]\ntime_aware = true\nmask_invalid_actions = true\n\
         [training]\nmax_episodes = 10\nmax_steps_per_episode = 20\n",
    )
    .unwrap();
    train(&dir, &["--config", "t.toml"]);
    let out = pickplace_ok_in(
        &dir,
        &["export", "run", "--onnx", "t.onnx", "--state-vector"],
    );
    assert!(
        out.contains("input  state float32 [batch, 4]")
            && out.contains("input  steps_taken float32 [batch, 1]")
            && out.contains("T = 20"),
        "{out}"
    );
    // Its observation graph reads the observation with the time feature: 16 + 4 + 1 inputs.
    let out = pickplace_ok_in(&dir, &["export", "run", "--onnx", "o.onnx"]);
    assert!(out.contains("observation float32 [batch, 17]"), "{out}");
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_is_refused_naming_it() {
    let dir = scratch("export", "bad");
    train(&dir, &["--preset", "bit-flip-dqn", "--episodes", "3"]);
    let run = dir.join("run");
    let run = run.to_str().unwrap();
    let file = dir.join("x.onnx");
    let file = file.to_str().unwrap();
    let cases: Vec<(Vec<&str>, u8, &str)> = vec![
        (
            vec!["export", "/nonexistent/run", "--onnx", file],
            2,
            "cannot read /nonexistent/run",
        ),
        (
            vec!["export", run, "--onnx", "/nonexistent/x.onnx"],
            2,
            "the folder /nonexistent does not exist",
        ),
        (
            vec!["export", run, "--onnx", dir.to_str().unwrap()],
            2,
            "a folder, expected a file to write",
        ),
        (
            vec!["export", run, "--onnx", file, "--state-vector"],
            2,
            "cannot export the state-vector graph of a bit-flip agent: the bit-flip task has \
             no lesson state vector",
        ),
        (
            vec!["export", run, "--onnx", file, "--mask", "--q-only"],
            2,
            "cannot export a mask input with only the q_values output",
        ),
        (vec!["export", run], 2, "--onnx <FILE>"),
    ];
    for (args, code, message) in cases {
        let o = pickplace(&args);
        assert_eq!(
            o.status.code(),
            Some(code as i32),
            "{args:?}: {}",
            stderr(&o)
        );
        assert!(stderr(&o).contains(message), "{args:?}: {}", stderr(&o));
        assert!(!Path::new(file).exists(), "{args:?} wrote the file");
    }
    // The bit-flip agent's observation graph is exported (10 bits and the goal, 10 actions).
    let out = pickplace_ok_in(&dir, &["export", "run", "--onnx", "x.onnx"]);
    assert!(
        out.contains("observation float32 [batch, 20]") && out.contains("[batch, 10]"),
        "{out}"
    );
    // A file that cannot be written (sysfs refuses even root) exits 1, naming it.
    if Path::new("/sys/kernel").is_dir() {
        let o = pickplace(&["export", run, "--onnx", "/sys/pickplace-export-test.onnx"]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("cannot write /sys/pickplace-export-test.onnx"),
            "{}",
            stderr(&o)
        );
    }
    let _ = fs::remove_dir_all(&dir);
}

/// A belief agent (`env.belief`) under sensor noise acts on its belief, which one state vector
/// does not carry: its state-vector graph is refused, naming it; its observation graph (the
/// belief's expected encoding as input) is exported.
#[test]
fn a_belief_agents_state_vector_graph_is_refused() {
    let dir = scratch("export", "belief");
    train(&dir, &["--preset", "doubting-2obj", "--episodes", "3"]);
    let o = pickplace(&[
        "export",
        dir.join("run").to_str().unwrap(),
        "--onnx",
        dir.join("x.onnx").to_str().unwrap(),
        "--state-vector",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("the state-vector graph of a belief agent under sensor noise"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.join("x.onnx").exists());
    let out = pickplace_ok_in(&dir, &["export", "run", "--onnx", "x.onnx"]);
    assert!(out.contains("observation float32 [batch, 43]"), "{out}");
    let _ = fs::remove_dir_all(&dir);
}
