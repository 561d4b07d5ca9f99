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

    // Run files that lead out of the folder or never end: refused at once, naming the file,
    // nothing of them shown (the issue's /dev/zero and /etc/shadow; /etc/passwd stands in for
    // a secret this test can read).
    #[cfg(unix)]
    for (file, target) in [
        ("episodes.csv", "/dev/zero"),
        ("config.toml", "/dev/zero"),
        ("summary.json", "/dev/zero"),
        ("config.toml", "/etc/shadow"),
        ("config.toml", "/etc/passwd"),
    ] {
        let path = run.join(file);
        let saved = fs::read(&path).unwrap();
        fs::remove_file(&path).unwrap();
        std::os::unix::fs::symlink(target, &path).unwrap();
        let t = std::time::Instant::now();
        let o = bin().arg("monitor").arg(&run).output().unwrap();
        fs::remove_file(&path).unwrap();
        fs::write(&path, saved).unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{file} -> {target}: {err}");
        assert!(
            err.contains(file) && err.contains("not a regular file"),
            "{err}"
        );
        assert!(!err.contains("root:"), "{err}");
        assert!(t.elapsed() < Duration::from_secs(5));
    }
    fs::remove_dir_all(root).unwrap();
}

// ---- hostile clients against a live run ------------------------------------------------------

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// A hostile request of `tests/fixtures/hostile/` for this server: line feeds as CRLF, the
/// port and token put in.
fn fixture(name: &str, port: u16, token: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hostile")
        .join(name);
    fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .replace('\n', "\r\n")
        .replace("{PORT}", &port.to_string())
        .replace("{TOKEN}", token)
        .into_bytes()
}

/// A `pickplace` child whose stdout and stderr lines are collected, each with when it came.
struct Watched {
    child: Child,
    lines: Arc<Mutex<Vec<(Instant, String)>>>,
}

impl Watched {
    fn spawn(cmd: &mut Command) -> Watched {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let out: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().unwrap());
        let err: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().unwrap());
        for stream in [out, err] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines() {
                    let Ok(line) = line else { break };
                    lines.lock().unwrap().push((Instant::now(), line));
                }
            });
        }
        Watched { child, lines }
    }

    /// When the first line containing `what` came, waiting up to `timeout` for it.
    fn line(&self, what: &str, timeout: Duration) -> (Instant, String) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(l) = self
                .lines
                .lock()
                .unwrap()
                .iter()
                .find(|(_, l)| l.contains(what))
            {
                return l.clone();
            }
            assert!(
                Instant::now() < deadline,
                "no {what:?} in:\n{}",
                self.output()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn output(&self) -> String {
        let lines = self.lines.lock().unwrap();
        lines.iter().map(|(_, l)| format!("{l}\n")).collect()
    }

    /// The monitor's address and token, from the "monitor: URL" line.
    fn monitor(&self) -> (SocketAddr, String) {
        let (_, line) = self.line("monitor: http://127.0.0.1:", Duration::from_secs(120));
        let url = line.split_whitespace().nth(1).unwrap();
        let rest = url.strip_prefix("http://127.0.0.1:").unwrap();
        let (port, token) = rest.split_once("/?token=").unwrap();
        (
            SocketAddr::from(([127, 0, 0, 1], port.parse().unwrap())),
            token.to_string(),
        )
    }

    /// The exit code and when the process ended, waiting up to `timeout`.
    fn exit(&mut self, timeout: Duration) -> (Option<i32>, Instant) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return (status.code(), Instant::now());
            }
            assert!(
                Instant::now() < deadline,
                "still running:\n{}",
                self.output()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Resident memory of the process, in KiB (`VmRSS`), and its peak (`VmHWM`).
    fn memory(&self) -> (u64, u64) {
        let status = fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|v| v.parse().ok())
                .unwrap_or(0)
        };
        (field("VmRSS:"), field("VmHWM:"))
    }

    fn signal(&self, name: &str) {
        let ok = Command::new("kill")
            .args([name, &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(ok.success());
    }
}

impl Drop for Watched {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One request with `Host` and the token header (and `Origin` for a POST), answered within
/// `within`: its status and body.
fn ask(
    addr: SocketAddr,
    method: &str,
    target: &str,
    token: &str,
    within: Duration,
) -> (u16, String) {
    let mut s = TcpStream::connect_timeout(&addr, within)
        .unwrap_or_else(|e| panic!("{method} {target}: cannot connect within {within:?}: {e}"));
    s.set_read_timeout(Some(within)).unwrap();
    s.set_write_timeout(Some(within)).unwrap();
    let host = format!("127.0.0.1:{}", addr.port());
    write!(
        s,
        "{method} {target} HTTP/1.1\r\nHost: {host}\r\nOrigin: http://{host}\r\n\
         X-Pickplace-Token: {token}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .unwrap_or_else(|e| panic!("{method} {target}: no answer within {within:?}: {e}"));
    let raw = String::from_utf8_lossy(&raw).into_owned();
    let status = raw.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    (
        status,
        raw.split_once("\r\n\r\n")
            .map(|(_, b)| b.to_string())
            .unwrap_or_default(),
    )
}

/// The soft limit on this process's open descriptors (`/proc/self/limits`).
fn descriptor_limit() -> usize {
    fs::read_to_string("/proc/self/limits")
        .ok()
        .and_then(|l| {
            l.lines()
                .find(|l| l.starts_with("Max open files"))
                .and_then(|l| l.split_whitespace().nth(3).map(str::to_string))
        })
        .and_then(|v| v.parse().ok())
        .unwrap_or(1024)
}

/// What a campaign sends at the live run.
struct Attack {
    /// Connections that send nothing.
    idle: usize,
    /// Connections trickling `slowloris.http` one byte a second (reopened when closed).
    tricklers: usize,
    /// Bytes of the one oversized header line (`oversized-header.http`).
    header_bytes: usize,
    /// Times `pipelined-asset.http` is sent on the connection that never reads.
    pipelined: usize,
    /// How long the attack runs before the second client comes.
    soak: Duration,
}

/// Opens up to `n` connections to `addr`, giving up after 20 failed tries (e.g. this process
/// ran out of descriptors).
fn connections(addr: SocketAddr, n: usize) -> Vec<TcpStream> {
    let mut out = Vec::with_capacity(n);
    let mut failed = 0;
    while out.len() < n && failed < 20 {
        match TcpStream::connect_timeout(&addr, Duration::from_secs(5)) {
            Ok(s) => out.push(s),
            Err(_) => failed += 1,
        }
    }
    out
}

/// The campaign: against `pickplace train --preset lesson-2obj-her --monitor` (3,000
/// episodes: still training throughout), idle connections, trickling slowloris connections, a
/// client pipelining requests without ever reading, and one endless header line; meanwhile a
/// second client must get the page, the state and stop the run, each within 2 s, and the
/// process must exit within 2 s of printing its summary (exit 130, interrupted). Prints what
/// it found.
fn attack_a_live_run(attack: &Attack) {
    let root = tmp(&format!("attack-{}", attack.tricklers));
    let bin = std::env::var_os("PICKPLACE_HOSTILE_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_pickplace")));
    let mut run = Watched::spawn(
        Command::new(&bin)
            .args([
                "train",
                "--preset",
                "lesson-2obj-her",
                "--monitor",
                "--port",
                "0",
            ])
            .args(["--holdout", "0", "--quiet", "--out"])
            .arg(root.join("run")),
    );
    let (addr, token) = run.monitor();
    let port = addr.port();
    // Training has begun once the first episode is on the board.
    let started = Instant::now();
    while !ask(
        addr,
        "GET",
        "/api/state?since=0",
        &token,
        Duration::from_secs(2),
    )
    .1
    .contains("\"episode\":")
    {
        assert!(started.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(50));
    }
    let before = run.memory();
    let t0 = Instant::now();

    // An endless header line, sent until the server refuses it.
    let header = {
        let head = fixture("oversized-header.http", port, &token);
        let bytes = attack.header_bytes;
        std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
            let mut w = s.try_clone().unwrap();
            let writer = std::thread::spawn(move || {
                let chunk = vec![b'a'; 1 << 20];
                let mut sent = 0;
                if w.write_all(&head).is_ok() {
                    while sent < bytes && w.write_all(&chunk).is_ok() {
                        sent += chunk.len();
                    }
                }
                sent
            });
            let mut answer = [0u8; 12];
            let got = s.read(&mut answer).unwrap_or(0);
            let status = String::from_utf8_lossy(&answer[..got])
                .get(9..12)
                .map(String::from);
            (status, writer.join().unwrap())
        })
    };
    // A client that pipelines requests for the largest asset and never reads.
    let pipeliner = {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_write_timeout(Some(Duration::from_secs(5))).unwrap();
        let one = fixture("pipelined-asset.http", port, &token);
        let _ = s.write_all(&one.repeat(attack.pipelined));
        s
    };
    // Descriptors: keep a margin for the rest of the test (and the test harness).
    let room = descriptor_limit().saturating_sub(256);
    let idle_n = attack.idle.min(room / 2);
    let trickle_n = attack.tricklers.min(room - idle_n);
    let idle = connections(addr, idle_n);
    let trickling = connections(addr, trickle_n);
    let opened = t0.elapsed();
    let stop_trickling = Arc::new(AtomicBool::new(false));
    let trickler = {
        let stop = stop_trickling.clone();
        let head = fixture("slowloris.http", port, &token);
        std::thread::spawn(move || {
            let mut streams: Vec<(TcpStream, usize)> =
                trickling.into_iter().map(|s| (s, 0)).collect();
            for (s, _) in &streams {
                s.set_nonblocking(true).unwrap();
            }
            let (mut reopened, mut bytes) = (0u64, 0u64);
            while !stop.load(Ordering::SeqCst) {
                for (s, k) in &mut streams {
                    let byte = head.get(*k).copied().unwrap_or(b'a');
                    match s.write(&[byte]) {
                        Ok(_) => {
                            *k += 1;
                            bytes += 1;
                        }
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                        Err(_) => {
                            // Closed by the server: come back, as an attacker would.
                            if let Ok(fresh) =
                                TcpStream::connect_timeout(&addr, Duration::from_millis(200))
                            {
                                fresh.set_nonblocking(true).unwrap();
                                *s = fresh;
                                *k = 0;
                                reopened += 1;
                            }
                        }
                    }
                }
                for _ in 0..10 {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
            (streams.len(), reopened, bytes)
        })
    };
    std::thread::sleep(attack.soak);
    let (status, written) = header.join().unwrap();
    assert_eq!(status.as_deref(), Some("431"), "the endless header line");
    let during = run.memory();

    // The second client: the page, the state, Stop — each within 2 s.
    let within = Duration::from_secs(2);
    if let Ok(Some(status)) = run.child.try_wait() {
        panic!("the run ended ({status}) under attack:\n{}", run.output());
    }
    let t = Instant::now();
    let (status, page) = ask(addr, "GET", &format!("/?token={token}"), &token, within);
    assert!(status == 200 && page.contains("Stop training"), "{status}");
    let page_took = t.elapsed();
    let (status, state) = ask(addr, "GET", "/api/state?since=0", &token, within);
    assert_eq!(status, 200);
    let state: serde_json::Value = serde_json::from_str(&state).unwrap();
    assert_eq!(state["runs"][0]["meta"]["status"]["state"], "running");
    let t = Instant::now();
    let (status, body) = ask(addr, "POST", "/api/stop", &token, within);
    assert_eq!((status, body.as_str()), (200, r#"{"stopping":true}"#));
    let stop_took = t.elapsed();
    let stopped = Instant::now();

    // The run ends as an interrupt, and the process exits within 2 s of its summary while
    // every hostile client is still connected.
    let (summary, _) = run.line("run folder:", Duration::from_secs(120));
    let (code, exited) = run.exit(Duration::from_secs(30));
    let after_summary = exited.duration_since(summary);
    stop_trickling.store(true, Ordering::SeqCst);
    let (trickling, reopened, trickled) = trickler.join().unwrap();
    println!(
        "campaign: {} idle, {trickling} trickling ({reopened} reopened after the server closed \
         them, {trickled} bytes trickled), 1 pipelining {} requests without reading, 1 header \
         line of {} MiB ({} MiB written before the refusal); opened in {opened:?}, then a soak \
         of {:?}",
        idle.len(),
        attack.pipelined,
        attack.header_bytes >> 20,
        written >> 20,
        attack.soak
    );
    println!("campaign: server {}", state["server"]);
    println!(
        "campaign: memory {} KiB before, {} KiB during (peak {} KiB); page in {page_took:?}, \
         stop in {stop_took:?}; exit {code:?} {:?} after the stop, {after_summary:?} after the \
         summary; {:?} in all",
        before.0,
        during.0,
        during.1,
        exited.duration_since(stopped),
        t0.elapsed()
    );
    assert_eq!(code, Some(130), "{}", run.output());
    assert!(after_summary < Duration::from_secs(2), "{after_summary:?}");
    assert!(page_took < within && stop_took < within);
    // Nothing of the header line is kept: the process grew by far less than was sent.
    assert!(
        during.0 < before.0 + 64 * 1024,
        "memory grew from {} KiB to {} KiB",
        before.0,
        during.0
    );
    let server = &state["server"];
    assert!(server["refused_heads"].as_u64().unwrap() >= 1, "{server}");
    if trickling + idle.len() > 256 {
        assert!(server["evicted"].as_u64().unwrap() >= 1, "{server}");
    }
    drop((idle, pipeliner));
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("run/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["stop"]["kind"], "interrupted");
    fs::remove_dir_all(root).unwrap();
}

/// The campaign, small enough for every `cargo test` (a few seconds): 200 idle and 300
/// trickling connections (past the cap of 256), a client pipelining 200 requests that never
/// reads, and a 64 MiB header line.
#[test]
fn hostile_clients_neither_lock_out_a_page_nor_delay_the_exit() {
    attack_a_live_run(&Attack {
        idle: 200,
        tricklers: 300,
        header_bytes: 64 << 20,
        pipelined: 200,
        soak: Duration::from_secs(2),
    });
}

/// The campaign at the issue's scale (`scripts/hostile-monitor.sh` runs it): 10,073 idle and
/// 2,000 trickling connections (scaled to this process's descriptor limit), 200 pipelined
/// requests and an 800 MiB header line, over 10 s.
#[test]
#[ignore = "long: thousands of connections; run by scripts/hostile-monitor.sh"]
fn hostile_clients_at_scale() {
    let env = |name: &str, default: usize| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    attack_a_live_run(&Attack {
        idle: env("PICKPLACE_HOSTILE_IDLE", 10_073),
        tricklers: env("PICKPLACE_HOSTILE_TRICKLERS", 2_000),
        header_bytes: env("PICKPLACE_HOSTILE_HEADER_MIB", 800) << 20,
        pipelined: 200,
        soak: Duration::from_secs(env("PICKPLACE_HOSTILE_SOAK_S", 10) as u64),
    });
}

// ---- the page kept open after training ---------------------------------------------------------

/// `train --monitor --monitor-keep` serves the finished run after training, saying so on the
/// terminal and on the page, until Ctrl-C: then it exits within 2 s with the run's code — 0
/// for a completed run, 130 for one stopped from the page — while a client that never reads
/// and an idle one are connected.
#[test]
fn the_page_is_kept_open_after_training_until_ctrl_c() {
    let root = tmp("keep");
    for (preset, stop, code) in [("fast-1obj", false, 0), ("lesson-2obj-her", true, 130)] {
        let mut run = Watched::spawn(
            bin()
                .args(["train", "--preset", preset, "--monitor", "--monitor-keep"])
                .args(["--port", "0", "--holdout", "0", "--quiet", "--out"])
                .arg(root.join(preset)),
        );
        let (addr, token) = run.monitor();
        let within = Duration::from_secs(2);
        if stop {
            let started = Instant::now();
            while ask(addr, "POST", "/api/stop", &token, within).0 != 200 {
                assert!(started.elapsed() < Duration::from_secs(60));
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        run.line("run folder:", Duration::from_secs(120));
        run.line("stays open", Duration::from_secs(10));
        // Still served, with the notice, after the run has ended.
        std::thread::sleep(Duration::from_millis(300));
        assert!(run.child.try_wait().unwrap().is_none(), "{}", run.output());
        let (status, state) = ask(addr, "GET", "/api/state?since=0", &token, within);
        assert_eq!(status, 200);
        let state: serde_json::Value = serde_json::from_str(&state).unwrap();
        assert!(
            state["notice"].as_str().unwrap().contains("Ctrl-C"),
            "{state}"
        );
        assert_eq!(state["runs"][0]["meta"]["status"]["state"], "finished");
        let _idle = TcpStream::connect(addr).unwrap();
        let mut stalled = TcpStream::connect(addr).unwrap();
        let _ =
            stalled.write_all(&fixture("pipelined-asset.http", addr.port(), &token).repeat(200));
        let sent = Instant::now();
        run.signal("-INT");
        let (exit, at) = run.exit(Duration::from_secs(10));
        let took = at.duration_since(sent);
        println!("kept page ({preset}): exit {exit:?} {took:?} after Ctrl-C");
        assert_eq!(exit, Some(code), "{}", run.output());
        assert!(took < Duration::from_secs(2), "{took:?}");
    }
    fs::remove_dir_all(root).unwrap();
}

/// Without a terminal (stdin here is not one) the monitor closes once training ends, as
/// `--no-monitor-keep` asks anywhere: the process exits about a second after its summary.
#[test]
fn without_a_terminal_the_monitor_closes_after_training() {
    let root = tmp("nokeep");
    let mut run = Watched::spawn(
        bin()
            .args(["train", "--preset", "fast-1obj", "--monitor", "--port", "0"])
            .args(["--holdout", "0", "--quiet", "--out"])
            .arg(root.join("run")),
    );
    let (summary, _) = run.line("run folder:", Duration::from_secs(120));
    let (exit, at) = run.exit(Duration::from_secs(10));
    assert_eq!(exit, Some(0), "{}", run.output());
    assert!(at.duration_since(summary) < Duration::from_secs(2));
    assert!(!run.output().contains("stays open"));
    fs::remove_dir_all(root).unwrap();
}

// ---- descriptors running out ---------------------------------------------------------------

/// With its descriptors capped at 40 (`prlimit`), `pickplace monitor RUN` meets 150 idle
/// connections: `accept` fails (EMFILE), the server counts it, gives the oldest incomplete
/// connection's descriptor to the next one, and a new client still gets the page and the state
/// — the port never closes.
#[test]
fn running_out_of_descriptors_never_ends_the_server() {
    if Command::new("prlimit").arg("--version").output().is_err() {
        eprintln!("skipped: no prlimit (util-linux) on this machine");
        return;
    }
    let root = tmp("emfile");
    let run = root.join("run");
    train(&run, "fast-1obj");
    let server = Watched::spawn(
        Command::new("prlimit")
            .arg("--nofile=40:40")
            .arg(env!("CARGO_BIN_EXE_pickplace"))
            .arg("monitor")
            .arg(&run)
            .args(["--port", "0"]),
    );
    let (addr, token) = server.monitor();
    let within = Duration::from_secs(2);
    for round in 0..2 {
        let idle = connections(addr, 150);
        assert_eq!(idle.len(), 150);
        let t = Instant::now();
        let (status, page) = ask(addr, "GET", &format!("/?token={token}"), &token, within);
        assert!(
            status == 200 && page.contains("Stop training"),
            "round {round}: {status}"
        );
        let (status, state) = ask(addr, "GET", "/api/state?since=0", &token, within);
        assert_eq!(status, 200);
        let state: serde_json::Value = serde_json::from_str(&state).unwrap();
        let server_stats = &state["server"];
        assert!(
            server_stats["accept_errors"].as_u64().unwrap() >= 1,
            "{server_stats}"
        );
        assert!(
            server_stats["last_error"]
                .as_str()
                .unwrap()
                .contains("accept failed"),
            "{server_stats}"
        );
        println!(
            "descriptors out (round {round}): page and state in {:?}; {server_stats}",
            t.elapsed()
        );
    }
    drop(server);
    fs::remove_dir_all(root).unwrap();
}
