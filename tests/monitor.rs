//! Integration tests of `pickplace monitor RUN_DIR ...` through the built binary: the printed
//! URL serves the runs' records, and bad folders and busy ports are errors exiting with 2.
//! (The page itself is tested in a real browser: `scripts/browser-test.sh`.)

mod common;

use std::fs;
use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pickplace"))
}

fn tmp(name: &str) -> PathBuf {
    let dir = common::scratch("monitor-cli", name);
    let _ = fs::remove_dir_all(&dir);
    dir
}

fn train(out: &Path, preset: &str) {
    let o = bin()
        .args([
            "train",
            "--preset",
            preset,
            "--quiet",
            "--holdout",
            "0",
            "--out",
        ])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Ends the child this test started when dropped, whatever the test's outcome.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn get(host: &str, target: &str, token: &str) -> String {
    let mut s = TcpStream::connect(host).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(
        s,
        "GET {target} HTTP/1.1\r\nHost: {host}\r\nX-Pickplace-Token: {token}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).unwrap();
    assert!(raw.starts_with("HTTP/1.1 200"), "{raw}");
    raw.split_once("\r\n\r\n").unwrap().1.to_string()
}

#[test]
fn finished_runs_are_served_side_by_side() {
    let root = tmp("serve");
    let (a, b) = (root.join("a"), root.join("b"));
    train(&a, "fast-1obj");
    train(&b, "lesson-1obj-dqn");
    let child = bin()
        .arg("monitor")
        .args([&a, &b])
        .args(["--port", "0"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut server = Server(child);
    let mut line = String::new();
    BufReader::new(server.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    // "monitor: http://127.0.0.1:PORT/?token=HEX (Ctrl-C to stop)"
    let url = line.split_whitespace().nth(1).unwrap();
    let rest = url.strip_prefix("http://127.0.0.1:").expect(&line);
    let (port, token) = rest.split_once("/?token=").unwrap();
    let host = format!("127.0.0.1:{port}");
    let state: serde_json::Value =
        serde_json::from_str(&get(&host, "/api/state?since=0", token)).unwrap();
    let runs = state["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for (run, dir, name) in [
        (&runs[0], &a, "fast-1obj"),
        (&runs[1], &b, "lesson-1obj-dqn"),
    ] {
        assert_eq!(run["meta"]["name"], name);
        let rows = fs::read_to_string(dir.join("episodes.csv"))
            .unwrap()
            .lines()
            .count()
            - 1;
        assert_eq!(run["episodes"].as_array().unwrap().len(), rows);
        // The end as summary.json says, and the final agent's greedy episode to draw.
        let summary: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
        assert_eq!(run["meta"]["status"]["reason"], summary["stop"]["kind"]);
        assert!(run["frames"]["states"].as_array().unwrap().len() >= 2);
    }
    assert_eq!(state["can_stop"], false);
    drop(server);
    fs::remove_dir_all(root).unwrap();
}

#[test]
fn bad_folders_and_busy_ports_exit_with_2() {
    let root = tmp("bad");
    let missing = root.join("no-such-run");
    let o = bin().arg("monitor").arg(&missing).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no-such-run") && err.contains("not a folder"),
        "{err}"
    );

    let run = root.join("run");
    train(&run, "fast-1obj");
    let taken = TcpListener::bind(("127.0.0.1", 0)).unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let o = bin()
        .arg("monitor")
        .arg(&run)
        .args(["--port", &port])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("port {port}")) && err.contains("in use"),
        "{err}"
    );
    fs::remove_dir_all(root).unwrap();
}
