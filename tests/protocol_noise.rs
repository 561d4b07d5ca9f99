//! The noisy `pickplace env serve` through the binary (issue 11): reset and step answer
//! observations, `true_state` reveals the state that drives the dynamics, `outcomes` gives the
//! model's distribution of the true next state of a (state, action) and `observations` the
//! sensor model's distribution of the observation of a state, so an outside planner can use
//! the model. Every expected value is derived by hand from the noise model (README, "The
//! uncertain world: noise") and the lesson's shaped reward.

use std::io::Write;
use std::process::{Command, Stdio};

use serde_json::Value;

/// Answers of `pickplace env serve ARGS` to `requests`, parsed.
fn serve(args: &[&str], requests: &[String]) -> Vec<Value> {
    serve_text(args, requests)
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Answer lines of `pickplace env serve ARGS` to `requests` (a piped batch).
fn serve_text(args: &[&str], requests: &[String]) -> Vec<String> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(["env", "serve"])
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let mut stdin = child.stdin.take().unwrap();
    let text: String = requests.iter().map(|r| format!("{r}\n")).collect();
    let writer = std::thread::spawn(move || stdin.write_all(text.as_bytes()));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let answers: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    assert_eq!(answers.len(), requests.len());
    answers
}

fn lines(requests: &[&str]) -> Vec<String> {
    requests.iter().map(|r| r.to_string()).collect()
}

/// (state, probability, reward, terminated) of an `outcomes` answer.
fn outcomes(answer: &Value) -> Vec<(Value, f64, f64, bool)> {
    answer["outcomes"]
        .as_array()
        .unwrap_or_else(|| panic!("{answer}"))
        .iter()
        .map(|o| {
            (
                o["state"].clone(),
                o["probability"].as_f64().unwrap(),
                o["reward"].as_f64().unwrap(),
                o["terminated"].as_bool().unwrap(),
            )
        })
        .collect()
}

/// By hand on (1,3). Move noise 0.2, arm 1, object 2, target 3, move to 2 (action 4): it ends
/// on 2 with 0.8, on 1 (L − 1, the arm's own location: it stays) or 3 with 0.1 each; every
/// outcome earns the intended move's reward, +0.5 − 2 = −1.5. Grasp failure 0.2, arm and object
/// on 1: the pick holds with 0.8 (object position 0, arm state 1) and fails with 0.2, both
/// rewarded +1 − 2 = −1. A place onto the target solves the task: +2, terminated.
#[test]
fn outcomes_give_the_models_distribution() {
    let a = serve(
        &[
            "--objects",
            "1",
            "--locations",
            "3",
            "--noise",
            "grasp=0.2,move=0.2",
        ],
        &lines(&[
            r#"{"cmd":"outcomes","state":[1,0,2,3],"action":4}"#,
            r#"{"cmd":"outcomes","state":[1,0,1,3],"action":1}"#,
            r#"{"cmd":"outcomes","state":[3,1,0,3],"action":2}"#,
        ]),
    );
    let move_to_2 = outcomes(&a[0]);
    let expected = [
        ([2, 0, 2, 3], 0.8),
        ([1, 0, 2, 3], 0.1),
        ([3, 0, 2, 3], 0.1),
    ];
    assert_eq!(move_to_2.len(), 3);
    for (state, p) in expected {
        let o = move_to_2
            .iter()
            .find(|o| o.0 == serde_json::json!(state))
            .unwrap_or_else(|| panic!("{state:?} in {}", a[0]));
        assert!((o.1 - p).abs() < 1e-12 && o.2 == -1.5 && !o.3, "{o:?}");
    }
    let pick = outcomes(&a[1]);
    assert_eq!(pick.len(), 2);
    assert_eq!(pick[0].0, serde_json::json!([1, 1, 0, 3]));
    assert!((pick[0].1 - 0.8).abs() < 1e-12 && (pick[1].1 - 0.2).abs() < 1e-12);
    assert_eq!(pick[1].0, serde_json::json!([1, 0, 1, 3]));
    assert!(pick.iter().all(|o| o.2 == -1.0 && !o.3));
    assert_eq!(
        outcomes(&a[2]),
        [(serde_json::json!([3, 0, 3, 3]), 1.0, 2.0, true)]
    );
    // The answer's fields come in this order.
    let text = serve_text(
        &["--objects", "1", "--locations", "3"],
        &lines(&[r#"{"cmd":"outcomes","state":[3,1,0,3],"action":2}"#]),
    );
    assert_eq!(
        text[0],
        r#"{"outcomes":[{"state":[3,0,3,3],"probability":1.0,"reward":2.0,"terminated":true}]}"#
    );
}

/// Every step's true next state is one of the outcomes of (true state, action) with positive
/// probability, and the outcomes of every request sum to 1: the sampler draws from the same
/// list. Under sensor noise the observation `step` answers differs from `true_state` at times,
/// is always one of the `observations` of the true state, and `terminated` follows the true
/// state.
#[test]
fn steps_sample_the_outcomes_and_observations_the_sensor_model() {
    let noise = "grasp=0.3,slip=0.2,move=0.3,push=0.1,sensor=0.3";
    let args = ["--objects", "2", "--locations", "5", "--noise", noise];
    // 60 steps of actions cycling through all seven, each step wrapped in model requests.
    let mut requests = vec![r#"{"cmd":"reset","seed":11}"#.to_string()];
    for k in 0..60 {
        let action = 1 + k % 7;
        requests.push(r#"{"cmd":"true_state"}"#.into());
        requests.push(format!(r#"{{"cmd":"outcomes","action":{action}}}"#));
        requests.push(format!(r#"{{"cmd":"step","action":{action}}}"#));
        requests.push(r#"{"cmd":"true_state"}"#.into());
        requests.push(r#"{"cmd":"observations"}"#.into());
    }
    let answers = serve(&args, &requests);
    let (mut differ, mut noisy) = (0, 0);
    for k in 0..60 {
        let a = &answers[1 + 5 * k..1 + 5 * (k + 1)];
        let list = outcomes(&a[1]);
        let total: f64 = list.iter().map(|o| o.1).sum();
        assert!((total - 1.0).abs() < 1e-12, "{}", a[1]);
        noisy += (list.len() > 1) as usize;
        let next = &a[3]["true_state"];
        let o = list
            .iter()
            .find(|o| &o.0 == next)
            .unwrap_or_else(|| panic!("step {k}: {next} not in {}", a[1]));
        assert!(o.1 > 0.0);
        assert_eq!(
            a[2]["reward"].as_f64().unwrap(),
            o.2,
            "the step's reward is the model's"
        );
        assert_eq!(a[2]["terminated"].as_bool().unwrap(), o.3);
        let observed = &a[2]["state"];
        differ += (observed != next) as usize;
        let sensor = a[4]["observations"].as_array().unwrap();
        let total: f64 = sensor
            .iter()
            .map(|o| o["probability"].as_f64().unwrap())
            .sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert!(sensor.iter().any(|o| &o["state"] == observed), "step {k}");
    }
    assert!(differ > 5 && noisy > 30, "{differ} {noisy}");
}

/// Without noise `outcomes` is the lesson's transition with probability 1 (what `pickplace env
/// transition` answers) and `true_state` the state; bad model requests are answered with an
/// error naming the problem, and the stream goes on.
#[test]
fn model_requests_without_noise_and_bad_ones() {
    let a = serve(
        &["--objects", "1", "--locations", "3"],
        &lines(&[
            r#"{"cmd":"outcomes","action":4}"#,
            r#"{"cmd":"true_state"}"#,
            r#"{"cmd":"outcomes","state":[1,0,2,3],"action":4}"#,
            r#"{"cmd":"outcomes","state":[1,0,2,3],"action":9}"#,
            r#"{"cmd":"outcomes","state":[1,0,2],"action":4}"#,
            r#"{"cmd":"outcomes","state":[1,0,2,3]}"#,
            r#"{"cmd":"reset","seed":3}"#,
            r#"{"cmd":"true_state"}"#,
            r#"{"cmd":"observations","state":[1,0,2,3]}"#,
        ]),
    );
    assert!(
        a[0]["error"].as_str().unwrap().contains("no episode yet"),
        "{}",
        a[0]
    );
    assert!(a[1]["error"].as_str().unwrap().contains("no episode yet"));
    assert_eq!(
        outcomes(&a[2]),
        [(serde_json::json!([2, 0, 2, 3]), 1.0, -1.5, false)]
    );
    assert!(a[3]["error"].as_str().unwrap().contains('9'), "{}", a[3]);
    assert!(a[4]["error"].is_string(), "{}", a[4]);
    assert!(
        a[5]["error"].as_str().unwrap().contains("action"),
        "{}",
        a[5]
    );
    assert_eq!(a[7]["true_state"], a[6]["state"]);
    assert_eq!(a[8]["observations"].as_array().unwrap().len(), 1);
    // Too many observations to list: an error, not an exhausted machine.
    let big = serve(
        &[
            "--objects",
            "8",
            "--locations",
            "250",
            "--noise",
            "sensor=0.1",
        ],
        &lines(&[r#"{"cmd":"reset","seed":1}"#, r#"{"cmd":"observations"}"#]),
    );
    assert!(
        big[1]["error"]
            .as_str()
            .unwrap()
            .contains("more than the limit of 100000"),
        "{}",
        big[1]
    );
    // A bad noise on the command line is bad input: exit 2.
    let o = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args([
            "env",
            "serve",
            "--objects",
            "1",
            "--locations",
            "3",
            "--noise",
            "grasp=2",
        ])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("noise.grasp = 2"));
}
