//! Integration tests of `pickplace train`, `eval` and `sim --agent` through the built binary:
//! run folders, determinism, checkpoints and bad input.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

use common::pickplace;

/// A fresh scratch path for one test (the folder itself not created).
fn tmp(name: &str) -> PathBuf {
    let dir = common::scratch("cli", name);
    let _ = fs::remove_dir_all(&dir);
    dir
}

fn train(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--preset",
        "fast-1obj",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    let o = pickplace(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

/// episodes.csv without its last column (wall time).
fn episodes_without_wall_time(dir: &Path) -> String {
    fs::read_to_string(dir.join("episodes.csv"))
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').unwrap().0.to_string())
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_run_writes_its_folder_and_repeats_bit_for_bit() {
    let (a, b) = (tmp("a"), tmp("b"));
    let out = train(&a, &["--seed", "3"]);
    train(&b, &["--seed", "3"]);
    for f in [
        "config.toml",
        "episodes.csv",
        "evaluations.csv",
        "summary.json",
        "agent/agent.safetensors",
        "agent/agent.json",
    ] {
        assert!(a.join(f).is_file(), "{f} missing");
    }
    assert_eq!(
        episodes_without_wall_time(&a),
        episodes_without_wall_time(&b)
    );
    assert_eq!(
        fs::read(a.join("agent/agent.safetensors")).unwrap(),
        fs::read(b.join("agent/agent.safetensors")).unwrap()
    );
    let config = fs::read_to_string(a.join("config.toml")).unwrap();
    assert!(
        config.contains("seed = 3") && config.contains("[agent.optimizer]"),
        "{config}"
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("held-out:     success"), "{text}");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(a.join("summary.json")).unwrap()).unwrap();
    assert!(summary["holdout"]["success_rate"].as_f64().unwrap() >= 0.95);

    let c = tmp("c");
    train(&c, &["--seed", "4"]);
    assert_ne!(
        episodes_without_wall_time(&a),
        episodes_without_wall_time(&c)
    );

    // eval --json on the saved agent.
    let e = pickplace(&[
        "eval",
        "--agent",
        a.to_str().unwrap(),
        "--episodes",
        "200",
        "--json",
    ]);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    for key in ["success_rate", "mean_return", "mean_steps", "episodes"] {
        assert!(v.get(key).is_some(), "{key} missing in {v}");
    }
    assert_eq!(v["episodes"], 200);
    assert!(v["success_rate"].as_f64().unwrap() >= 0.95);

    // sim with the agent, trajectories as JSON lines.
    let traj = a.join("traj.jsonl");
    let s = pickplace(&[
        "sim",
        "--agent",
        a.to_str().unwrap(),
        "--episodes",
        "2",
        "--trajectories",
        traj.to_str().unwrap(),
    ]);
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let text = String::from_utf8(s.stdout).unwrap();
    assert!(
        text.contains("greedy agent") && text.contains("-> solved after 4 steps"),
        "{text}"
    );
    let lines: Vec<serde_json::Value> = fs::read_to_string(&traj)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 8);
    assert_eq!(lines[3]["terminated"], true);
    assert_eq!(lines[3]["reward"], 2.0);

    // Flags that do not apply with an agent are refused, never silently ignored: `sim` takes
    // no task with an agent; `eval` takes one (both flags) for an entity agent's transfer only.
    let wrong = pickplace(&["sim", "--agent", a.to_str().unwrap(), "--objects", "2"]);
    assert_eq!(wrong.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        stderr.contains("--objects 2 does not apply with --agent"),
        "{stderr}"
    );
    let wrong = pickplace(&["eval", "--agent", a.to_str().unwrap(), "--objects", "2"]);
    assert_eq!(wrong.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        stderr.contains("--objects and --locations go together"),
        "{stderr}"
    );
    let flags = ["--objects", "2", "--locations", "5"];
    let wrong = pickplace(&[&["eval", "--agent", a.to_str().unwrap()][..], &flags].concat());
    assert_eq!(wrong.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        stderr.contains("its critic is \"mlp\"") && stderr.contains("only an entity critic"),
        "{stderr}"
    );
    let wrong = pickplace(&["eval", "--agent", a.to_str().unwrap(), "--reward", "sparse"]);
    assert_eq!(wrong.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("cannot be used with"));
    for d in [a, b, c] {
        fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn bad_configs_and_checkpoints_exit_2_naming_the_problem() {
    let dir = tmp("bad");
    fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bad.toml");
    fs::write(&cfg, "[agent]\nmini_batch_size = 0\n").unwrap();
    let garbage = dir.join("agent.safetensors");
    fs::write(&garbage, b"not a checkpoint").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["train", "--config", cfg.to_str().unwrap()],
            "agent.mini_batch_size = 0",
        ),
        (
            vec!["train", "--config", "/nonexistent.toml"],
            "cannot read config /nonexistent.toml",
        ),
        (
            vec!["train", "--preset", "nope"],
            "invalid value 'nope' for '--preset <PRESET>'\n  [possible values: lesson-1obj-dqn, lesson-1obj-her",
        ),
        (
            vec!["train"],
            "<--preset <PRESET>|--config <CONFIG>|--resume <RUN>>",
        ),
        (
            vec!["eval", "--agent", garbage.to_str().unwrap()],
            "not a valid agent checkpoint",
        ),
        (
            vec!["eval", "--agent", "/nonexistent"],
            "cannot read /nonexistent: No such file",
        ),
        (
            vec!["eval", "--agent", dir.to_str().unwrap(), "--episodes", "0"],
            "0",
        ),
    ];
    for (args, needle) in cases {
        let o = pickplace(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    fs::remove_dir_all(dir).unwrap();
}

/// A run folder that cannot be created (in sysfs, which refuses even root — CI may run as root,
/// for whom a read-only folder is writable) is a file that could not be written: exit 1, as the
/// exit-code table says, naming the lock. An --out under a regular file is a bad path: exit 2.
#[test]
fn an_unwritable_run_folder_exits_1_and_a_path_under_a_file_2() {
    let train = |out: &Path| {
        pickplace(&[
            "train",
            "--preset",
            "fast-1obj",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
    };
    if Path::new("/sys/kernel").is_dir() {
        let o = train(Path::new("/sys/pickplace-test-run"));
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        assert!(
            stderr.contains("cannot take the lock /sys/pickplace-test-run/.lock"),
            "{stderr}"
        );
    }
    let dir = tmp("unwritable");
    fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    fs::write(&file, "not a folder").unwrap();
    let o = train(&file.join("run"));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("a-file/run: cannot read"), "{stderr}");
    fs::remove_dir_all(dir).unwrap();
}

/// `--gif` and `--trajectories` refuse a missing folder, naming it, with exit 2 (they created
/// it: a typo made `/nonexistent/` at the root), as `render --out` does; nothing is created.
#[test]
fn file_outputs_refuse_a_missing_folder() {
    let dir = tmp("missing-folder");
    let missing = dir.join("no-such-folder");
    let out = |name: &str| missing.join(name).to_str().unwrap().to_string();
    let task = ["--objects", "1", "--locations", "3", "--seed", "1"];
    let (gif, traj) = (out("p.gif"), out("t.jsonl"));
    let cases: Vec<Vec<&str>> = vec![
        vec!["plan", "--gif", &gif],
        vec!["sim", "--planner", "--gif", &gif],
        vec!["sim", "--planner", "--trajectories", &traj],
    ];
    for case in cases {
        let args: Vec<&str> = case.iter().copied().chain(task).collect();
        let o = pickplace(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains("does not exist; create it first"),
            "{args:?}: {stderr}"
        );
        assert!(!missing.exists(), "{args:?} created {}", missing.display());
    }
}

/// Two objects with one target: a state every validator accepts (the environment steps it) but
/// no plan solves. Every planner and solver says so with exit 2 (the planner hit
/// `unreachable!` and exited 101).
#[test]
fn an_unreachable_goal_is_refused_by_every_planner_with_exit_2() {
    let task = [
        "--objects",
        "2",
        "--locations",
        "6",
        "--state",
        "1,0,2,3,4,4",
    ];
    let cases: [&[&str]; 7] = [
        &["plan"],
        &["plan", "--objective", "return"],
        &["plan", "--noise", "push=0.3"],
        &["eval", "--planner"],
        &["eval", "--policy", "replan", "--noise", "push=0.3"],
        &["eval", "--policy", "open-loop", "--noise", "slip=0.1"],
        &["eval", "--policy", "optimal", "--noise", "push=0.3"],
    ];
    for case in cases {
        let args: Vec<&str> = case.iter().chain(&task).copied().collect();
        let o = pickplace(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains("unreachable goal: objects 1 and 2 both have target 4"),
            "{args:?}: {stderr}"
        );
    }
}

/// The gap at every size: on (8,16) the evaluation completes with the gap from shortest plans
/// and, within the default bound, every start's best return; with a bound too small for any
/// best-return search each start's best return is missing, counted in the table and in
/// `--json`, and the rest is unchanged; an agent's evaluation goes on the same way. Bad bounds
/// exit 2 naming the value.
#[test]
fn the_planner_is_evaluated_with_its_gap_on_eight_objects() {
    let task = [
        "eval",
        "--planner",
        "--objects",
        "8",
        "--locations",
        "16",
        "--episodes",
        "20",
    ];
    let table = pickplace(&task);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(
        table.status.success(),
        "{}",
        String::from_utf8_lossy(&table.stderr)
    );
    assert!(text.contains("optimality gap:      1.0000"), "{text}");
    assert!(text.contains("(best-return optimum -"), "{text}");
    let json = |extra: &[&str]| {
        let args: Vec<&str> = task.iter().chain(extra).copied().collect();
        let o = pickplace(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let full = json(&["--json"]);
    assert_eq!(full["episodes"], 20);
    assert_eq!(full["success_rate"], 1.0);
    assert_eq!(full["optimality_gap"], 1.0);
    assert_eq!(full["optimal_return_missing"], 0);
    assert!(full["optimal_mean_return"].as_f64().unwrap() >= full["mean_return"].as_f64().unwrap());

    let bounded = json(&["--best-return-states", "1000", "--json", "--per-start"]);
    assert_eq!(bounded["optimal_return_missing"], 20);
    assert!(bounded["optimal_mean_return"].is_null());
    for key in [
        "optimality_gap",
        "optimal_mean_steps",
        "mean_steps",
        "optimal_share",
    ] {
        assert_eq!(bounded[key], full[key], "{key}");
    }
    let starts = bounded["starts"].as_array().unwrap();
    assert!(
        starts
            .iter()
            .all(|s| s["optimal_return"].is_null() && s["optimal_steps"].as_u64() >= Some(32))
    );
    let args: Vec<&str> = task
        .iter()
        .chain(&["--best-return-states", "1000"])
        .copied()
        .collect();
    let text = String::from_utf8(pickplace(&args).stdout).unwrap();
    assert!(
        text.contains("best-return optimum: missing for 20 of 20 starts, whose searches needed more than 1000 states"),
        "{text}"
    );
    let off = json(&["--no-best-return", "--json"]);
    assert!(off["optimal_return_missing"].is_null() && off["optimal_mean_return"].is_null());
    assert_eq!(off["optimality_gap"], 1.0);

    // An agent: a best-return bound of one state fits no search; its evaluation completes.
    let agent = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/runs/format1-94d868a-fast-1obj"
    );
    let o = pickplace(&[
        "eval",
        "--agent",
        agent,
        "--episodes",
        "30",
        "--best-return-states",
        "1",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["optimal_return_missing"], 30);
    assert_eq!(v["optimal_mean_steps"], 4.0);
    assert!(v["optimality_gap"].as_f64().is_some());

    for bad in ["0", "-3", "many", "1e6", ""] {
        let args: Vec<&str> = task
            .iter()
            .chain(&["--best-return-states", bad])
            .copied()
            .collect();
        let o = pickplace(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {stderr}");
        assert!(
            stderr.contains(&format!("invalid value '{bad}' for '--best-return-states")),
            "{bad:?}: {stderr}"
        );
    }
}

/// The exact solver's cap is an option of every command that uses the solver: below a task's
/// transition bound `eval` reports without the stochastic optimum, naming the limit, and `plan
/// --noise` and `--policy optimal` refuse with exit 2; at the bound they solve. Bad values
/// exit 2 naming the value, and a cap without noise is refused.
#[test]
fn the_solver_cap_is_an_option_with_clear_errors() {
    // (2,6) under push 0.3: 6 · (30 + 2 · 6) = 252 states × 5 · (1 + 1 + 1 + 5) = 10,080
    // transitions at most.
    let task = ["--objects", "2", "--locations", "6", "--noise", "push=0.3"];
    let run = |args: &[&str]| {
        let all: Vec<&str> = args.iter().chain(&task).copied().collect();
        pickplace(&all)
    };
    let o = run(&[
        "eval",
        "--policy",
        "replan",
        "--episodes",
        "20",
        "--json",
        "--max-transitions",
        "10079",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let reference = v["reference"].as_str().unwrap();
    assert!(
        reference.starts_with("none: ")
            && reference.contains("up to 10080 transitions, more than the limit of 10079"),
        "{reference}"
    );
    let o = run(&[
        "eval",
        "--policy",
        "replan",
        "--episodes",
        "20",
        "--json",
        "--max-transitions",
        "10_080",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["reference"], "stochastic optimum");
    for args in [
        &["eval", "--policy", "optimal", "--episodes", "5"][..],
        &["plan", "--seed", "1"],
        &["sim", "--policy", "optimal", "--episodes", "1"],
    ] {
        let small: Vec<&str> = args
            .iter()
            .chain(&["--max-transitions", "1000"])
            .copied()
            .collect();
        let o = run(&small);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains("more than the limit of 1000"),
            "{args:?}: {stderr}"
        );
        let fits: Vec<&str> = args
            .iter()
            .chain(&["--max-transitions", "10080"])
            .copied()
            .collect();
        let o = run(&fits);
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    for bad in ["0", "-1", "ten", "2.5e7", ""] {
        for cmd in [
            &["eval", "--policy", "replan"][..],
            &["plan", "--seed", "1"],
            &["sim", "--policy", "optimal"],
        ] {
            let args: Vec<&str> = cmd
                .iter()
                .chain(&["--max-transitions", bad])
                .copied()
                .collect();
            let o = run(&args);
            let stderr = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
            assert!(
                stderr.contains(&format!(
                    "invalid value '{bad}' for '--max-transitions <N>'"
                )) && stderr.contains("expected a whole number of at least 1"),
                "{args:?}: {stderr}"
            );
        }
    }
    let o = pickplace(&[
        "plan",
        "--objects",
        "2",
        "--locations",
        "6",
        "--seed",
        "1",
        "--max-transitions",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--max-transitions applies with --noise only")
    );
}

#[test]
fn plan_and_planner_evaluation_match_the_reference() {
    // The (2,6) swap start: 12 steps, return −26.51 (the lesson's code gives the same).
    let o = pickplace(&[
        "plan",
        "--objects",
        "2",
        "--locations",
        "6",
        "--state",
        "1,0,2,3,3,2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["steps"], 12);
    assert!((v["return"].as_f64().unwrap() + 26.51).abs() < 1e-9);
    assert_eq!(v["actions"].as_array().unwrap().len(), 12);
    assert!(
        String::from_utf8(o.stdout)
            .unwrap()
            .starts_with(r#"{"actions":["#)
    );

    let o = pickplace(&[
        "eval",
        "--planner",
        "--objects",
        "2",
        "--locations",
        "6",
        "--all-starts",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["success_rate"], 1.0);
    assert_eq!(v["episodes"], 2520);
    assert!((v["mean_steps"].as_f64().unwrap() - 8.16).abs() < 1e-9);
    assert!((v["optimality_gap"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert!((v["optimal_share"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert_eq!(v["invalid_action_rate"], 0.0);

    let bad = pickplace(&[
        "plan",
        "--objects",
        "2",
        "--locations",
        "6",
        "--state",
        "1,0,2,9,3,2",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("objects_pos(2) = 9"));
}

#[test]
fn the_lessons_unreachable_stop_value_is_warned_about() {
    let out = tmp("warn");
    let o = pickplace(&[
        "train",
        "--preset",
        "lesson-1obj-dqn",
        "--episodes",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--holdout",
        "0",
    ]);
    assert!(o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("warning: stop_training_value 1.9") && stderr.contains("exactly -1.0000"),
        "{stderr}"
    );
    let o = pickplace(&[
        "train",
        "--preset",
        "fast-1obj",
        "--episodes",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--holdout",
        "0",
    ]);
    assert!(!String::from_utf8_lossy(&o.stderr).contains("warning"));
    fs::remove_dir_all(out).unwrap();
}

#[test]
fn a_closed_stdout_ends_quietly() {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args([
            "sim",
            "--objects",
            "2",
            "--locations",
            "6",
            "--episodes",
            "200",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0));
    assert!(
        o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn pictures_from_the_command_line() {
    let dir = tmp("pics");
    fs::create_dir_all(&dir).unwrap();
    let png = dir.join("frame.png");
    let o = pickplace(&[
        "render",
        "--objects",
        "2",
        "--locations",
        "6",
        "--state",
        "2,1,0,3,2,5",
        "--reward",
        "-2.01",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(&fs::read(&png).unwrap()[1..4], b"PNG");
    let svg = dir.join("frame.svg");
    let o = pickplace(&[
        "render",
        "--objects",
        "1",
        "--locations",
        "3",
        "--state",
        "3,0,3,3",
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let text = fs::read_to_string(&svg).unwrap();
    assert!(text.contains("Loc 3") && text.contains("EPISODE COMPLETED!"));
    for (args, needle) in [
        (
            vec![
                "render",
                "--objects",
                "2",
                "--locations",
                "6",
                "--state",
                "2,1,0,3",
                "--out",
                "x.png",
            ],
            "length 4, expected 6",
        ),
        (
            vec![
                "render",
                "--objects",
                "1",
                "--locations",
                "3",
                "--state",
                "1,0,2,3",
                "--out",
                "x.jpg",
            ],
            "jpg",
        ),
        (vec!["plot", dir.to_str().unwrap()], "episodes.csv"),
        (vec!["plot", "/nonexistent-run"], "/nonexistent-run"),
        (vec!["sim", "--gif", "x.gif", "--fps", "0"], "--fps 0"),
    ] {
        let o = pickplace(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }

    // A planner episode as a GIF: one frame per state, 13 for the 12-step swap plan.
    let gif_path = dir.join("plan.gif");
    let o = pickplace(&[
        "plan",
        "--objects",
        "2",
        "--locations",
        "6",
        "--state",
        "1,0,2,3,3,2",
        "--gif",
        gif_path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let count_frames = |path: &Path| {
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::Indexed);
        let mut decoder = options.read_info(fs::File::open(path).unwrap()).unwrap();
        let mut n = 0;
        while decoder.read_next_frame().unwrap().is_some() {
            n += 1;
        }
        n
    };
    assert_eq!(count_frames(&gif_path), 13);
    let sim_gif = dir.join("sim.gif");
    let o = pickplace(&[
        "sim",
        "--planner",
        "--objects",
        "1",
        "--locations",
        "3",
        "--episodes",
        "1",
        "--gif",
        sim_gif.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(count_frames(&sim_gif), 5);

    // A training run draws its own progress plot; `plot` redraws several runs on one figure.
    let run = dir.join("run");
    train(&run, &[]);
    assert!(
        run.join("training-progress.png").is_file() && run.join("training-progress.svg").is_file()
    );
    let both = dir.join("both.svg");
    let o = pickplace(&[
        "plot",
        run.to_str().unwrap(),
        run.to_str().unwrap(),
        "--x",
        "steps",
        "--out",
        both.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(fs::read_to_string(&both).unwrap().contains("<svg"));
    fs::remove_dir_all(dir).unwrap();
}

/// Training twice never overwrites a run silently: the default folder gets a numbered sibling,
/// an explicit --out that holds a run is refused unless --force, and --force clears only runs.
#[test]
fn a_second_run_goes_to_a_fresh_folder_or_is_refused() {
    let work = tmp("twice");
    fs::create_dir_all(&work).unwrap();
    let run_here = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_pickplace"))
            .args(args)
            .current_dir(&work)
            .output()
            .unwrap()
    };
    let quick = [
        "train",
        "--preset",
        "fast-1obj",
        "--episodes",
        "3",
        "--holdout",
        "0",
        "--quiet",
    ];
    for expected in ["runs/fast-1obj", "runs/fast-1obj-2", "runs/fast-1obj-3"] {
        let o = run_here(&quick);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout);
        assert!(
            text.contains(&format!("run folder:   {expected}\n")),
            "{text}"
        );
    }
    let out = work.join("mine");
    let with_out = |extra: &[&str]| {
        let mut args = quick.to_vec();
        args.extend_from_slice(&["--out", out.to_str().unwrap()]);
        args.extend_from_slice(extra);
        run_here(&args)
    };
    assert!(with_out(&[]).status.success());
    fs::create_dir_all(out.join("saved/old")).unwrap();
    let again = with_out(&[]);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already holds a run"));
    assert!(with_out(&["--force"]).status.success());
    assert!(!out.join("saved/old").exists(), "--force clears saved/ too");
    // A folder with other things in it is never a run folder, and never cleared.
    let other = work.join("notes");
    fs::create_dir_all(&other).unwrap();
    fs::write(other.join("todo.txt"), "keep me").unwrap();
    let mut args = quick.to_vec();
    args.extend_from_slice(&["--out", other.to_str().unwrap(), "--force"]);
    let o = run_here(&args);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("not a run") && e.contains("todo.txt"), "{e}");
    assert_eq!(
        fs::read_to_string(other.join("todo.txt")).unwrap(),
        "keep me"
    );
    // Nor is the config file being trained from deleted by --force.
    fs::copy(out.join("config.toml"), out.join("my.toml")).unwrap();
    let o = run_here(&[
        "train",
        "--config",
        out.join("my.toml").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--force",
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("would delete the config file"));
    assert!(out.join("my.toml").is_file());
    fs::remove_dir_all(work).unwrap();
}

/// Bit-flip agents can be inspected after training: `eval` against the optimum (one step per
/// differing bit) and `sim` with one line per step.
#[test]
fn bit_flip_agents_can_be_evaluated_and_simulated() {
    let dir = tmp("bitflip");
    let o = pickplace(&[
        "train",
        "--preset",
        "bit-flip-her",
        "--episodes",
        "100",
        "--holdout",
        "0",
        "--quiet",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let e = pickplace(&[
        "eval",
        "--agent",
        dir.to_str().unwrap(),
        "--episodes",
        "50",
        "--json",
    ]);
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let v: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    assert_eq!(v["episodes"], 50);
    assert!(v["optimal_mean_steps"].as_f64().unwrap() > 0.0);
    assert!(v["optimality_gap"].as_f64().unwrap() >= 1.0 - 1e-12);
    let s = pickplace(&["sim", "--agent", dir.to_str().unwrap(), "--episodes", "2"]);
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let text = String::from_utf8_lossy(&s.stdout);
    assert!(
        text.contains("bit-flip with 10 bits") && text.contains("step   1: flip"),
        "{text}"
    );
    let g = pickplace(&["sim", "--agent", dir.to_str().unwrap(), "--gif", "x.gif"]);
    assert_eq!(g.status.code(), Some(2));
    fs::remove_dir_all(dir).unwrap();
}

/// `experiment seeds` trains one run per seed, aggregates their summaries, and reads finished
/// runs back the next time instead of training them again; `--set` overrides reach the runs.
#[test]
fn a_seed_experiment_aggregates_runs_and_skips_finished_ones() {
    let out = tmp("seed-experiment");
    let args = [
        "experiment",
        "seeds",
        "--preset",
        "fast-1obj",
        "--seeds",
        "0-1",
        "--set",
        "training.max_episodes=200",
        "--out",
        out.to_str().unwrap(),
    ];
    let first = pickplace(&args);
    assert!(first.status.success(), "{first:?}");
    let table = String::from_utf8_lossy(&first.stdout).into_owned();
    assert!(
        table.contains("| 0 | ") && table.contains("| 1 | "),
        "{table}"
    );
    assert!(table.contains("IQM [95 % interval]"), "{table}");
    let results: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    for seed in 0..2u64 {
        let summary: serde_json::Value = serde_json::from_str(
            &fs::read_to_string(out.join(format!("seed-{seed}/summary.json"))).unwrap(),
        )
        .unwrap();
        let row = &results["rows"][seed as usize];
        assert_eq!(row["seed"], seed);
        assert_eq!(row["env_steps"], summary["total_steps"]);
        assert_eq!(row["success_rate"], summary["holdout"]["success_rate"]);
        let config = fs::read_to_string(out.join(format!("seed-{seed}/config.toml"))).unwrap();
        assert!(config.contains("max_episodes = 200"), "{config}");
    }
    assert!(out.join("results.md").is_file());
    let again = pickplace(&args);
    assert!(again.status.success());
    assert_eq!(String::from_utf8_lossy(&again.stdout), table);
    assert!(String::from_utf8_lossy(&again.stderr).contains("finished before, read back"));
    // A run cut short by an interrupt is not a finished one: it is trained again.
    let summary = out.join("seed-1/summary.json");
    let text = fs::read_to_string(&summary).unwrap();
    fs::write(
        &summary,
        text.replace("\"max-episodes\"", "\"interrupted\"")
            .replace("\"criterion\"", "\"interrupted\""),
    )
    .unwrap();
    let third = pickplace(&args);
    assert!(third.status.success());
    let log = String::from_utf8_lossy(&third.stderr);
    assert!(
        log.contains("seed-0: finished before") && log.contains("seed-1: training seed 1"),
        "{log}"
    );
    let bad = pickplace(&[
        "experiment",
        "seeds",
        "--preset",
        "fast-1obj",
        "--set",
        "agent.learn_rat=1",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("learn_rat"));
    fs::remove_dir_all(out).unwrap();
}

/// `experiment scale` gives one row per number of objects — the seed table's figures of its
/// runs, A*'s time per plan and the agents' per decision — and a figure; finished runs are read
/// back; a seed count per preset that does not match is refused (exit 2).
#[test]
fn a_scale_experiment_has_a_row_per_number_of_objects() {
    let out = tmp("scale-experiment");
    fs::create_dir_all(&out).unwrap();
    let two = out.join("tiny-2obj.toml");
    fs::write(
        &two,
        "[env]\nobjects = 2\nlocations = 4\nencoding = \"one-hot-sorted\"\n\
         [agent]\nhidden = [16, 16]\nmask_invalid_actions = true\n\
         [training]\nmax_episodes = 30\nmax_steps_per_episode = 20\n",
    )
    .unwrap();
    let presets = format!("fast-1obj,{}", two.display());
    let grid = out.join("grid");
    let args = [
        "experiment",
        "scale",
        "--presets",
        &presets,
        "--seeds",
        "2,1",
        "--timing-starts",
        "20",
        "--out",
        grid.to_str().unwrap(),
    ];
    let first = pickplace(&args);
    assert!(first.status.success(), "{first:?}");
    let md = String::from_utf8_lossy(&first.stdout).into_owned();
    assert!(md.contains("| 1 | 3 | `fast-1obj` | 2 | 100.0"), "{md}");
    assert!(md.contains("| 2 | 4 | `"), "{md}");
    let results: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(grid.join("results.json")).unwrap()).unwrap();
    let rows = results.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[1]["objects"], 2);
    assert_eq!(rows[1]["table"]["rows"].as_array().unwrap().len(), 1);
    assert!(rows[0]["plan_us_median"].as_f64().unwrap() > 0.0);
    assert!(rows[0]["decision_us"].as_f64().unwrap() > 0.0);
    // fast-1obj's plans from (1,3) starts take 4 steps each (README, the planner's reference).
    assert_eq!(rows[0]["plan_mean_steps"], 4.0);
    assert!(grid.join("scale.png").is_file() && grid.join("results.md").is_file());
    let again = pickplace(&args);
    assert!(again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("finished before, read back"));
    let bad = pickplace(&[
        "experiment",
        "scale",
        "--presets",
        "fast-1obj",
        "--seeds",
        "1,2",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("expected one count per preset"),
        "{bad:?}"
    );
    fs::remove_dir_all(out).unwrap();
}
