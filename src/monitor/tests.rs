//! The monitor's server end to end over real sockets: token, Host and Origin checks, the state
//! API, the Stop button's request, and a busy port.

use std::io::{Read as _, Write as _};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use super::*;

/// Status code and body of one HTTP/1.1 request to `addr` with `Host: host` and extra header
/// lines `extra` (each ending in \r\n).
fn request(addr: SocketAddr, method: &str, target: &str, host: &str, extra: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {target} HTTP/1.1\r\nHost: {host}\r\n{extra}Content-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = String::new();
    s.read_to_string(&mut raw).unwrap();
    let status = raw[9..12].parse().unwrap();
    let body = raw
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

fn options(port: u16) -> MonitorOptions {
    MonitorOptions {
        port,
        stop: StopFlag::new(),
        limits: Limits::default(),
    }
}

fn token_of(m: &Monitor) -> String {
    m.url().split_once("token=").unwrap().1.to_string()
}

fn record(k: u64) -> EpisodeRecord {
    EpisodeRecord {
        episode: k,
        reward: 1.5,
        steps: 2,
        success: true,
        average_reward: 1.5,
        average_steps: 2.0,
        total_steps: 2 * k,
        q0: 0.5,
        epsilon: 0.25,
        mean_loss: 0.125,
        wall_seconds: 0.0,
    }
}

#[test]
fn the_page_needs_the_token_and_this_host() {
    let m = Monitor::start(options(0)).unwrap();
    let (addr, token) = (m.addr(), token_of(&m));
    assert!(addr.ip().is_loopback());
    assert!(
        m.url()
            .starts_with(&format!("http://127.0.0.1:{}/?token=", addr.port()))
    );
    assert_eq!(token.len(), 32);
    assert!(token.chars().all(|c| c.is_ascii_hexdigit()));
    let host = format!("127.0.0.1:{}", addr.port());

    let (status, body) = request(addr, "GET", &format!("/?token={token}"), &host, "");
    assert_eq!(status, 200);
    assert!(body.contains("Stop training"), "{body}");
    let local = format!("localhost:{}", addr.port());
    assert_eq!(
        request(addr, "GET", &format!("/?token={token}"), &local, "").0,
        200
    );

    assert_eq!(request(addr, "GET", "/", &host, "").0, 403);
    assert_eq!(request(addr, "GET", "/?token=00", &host, "").0, 403);
    // DNS rebinding: the right token, another site's name.
    let (status, body) = request(addr, "GET", &format!("/?token={token}"), "evil.example", "");
    assert_eq!(status, 403);
    assert!(body.contains("Host"), "{body}");
    // The assets carry no data and need no token; unknown paths are 404.
    let (status, js) = request(addr, "GET", "/assets/uPlot.iife.min.js", &host, "");
    assert_eq!(status, 200);
    assert!(js.contains("uPlot"));
    assert_eq!(
        request(addr, "GET", "/assets/../Cargo.toml", &host, "").0,
        404
    );
    // Another server gets another token.
    let other = Monitor::start(options(0)).unwrap();
    assert_ne!(token_of(&other), token);
}

#[test]
fn the_state_api_sends_what_a_page_has_not_seen() {
    let m = Monitor::start(options(0)).unwrap();
    let (addr, token) = (m.addr(), token_of(&m));
    let host = format!("127.0.0.1:{}", addr.port());
    let feed = m.add_run("demo");
    let config = TrainConfig::preset("fast-1obj").unwrap();
    feed.set_config(&config);
    feed.on_episode(&record(1));
    feed.on_episode(&record(2));

    assert_eq!(request(addr, "GET", "/api/state", &host, "").0, 403);
    let hdr = format!("{}: {token}\r\n", server::TOKEN_HEADER);
    let (status, body) = request(addr, "GET", "/api/state?since=0", &host, &hdr);
    assert_eq!(status, 200);
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    let run = &v["runs"][0];
    assert_eq!(run["meta"]["name"], "demo");
    assert!(
        run["meta"]["config_toml"]
            .as_str()
            .unwrap()
            .contains("fast-1obj")
    );
    assert_eq!(run["meta"]["max_episodes"], config.training.max_episodes);
    assert_eq!(run["episodes"].as_array().unwrap().len(), 2);
    assert_eq!(v["can_stop"], true);

    feed.on_episode(&record(3));
    let seq = v["seq"].as_u64().unwrap();
    let (_, body) = request(
        addr,
        "GET",
        &format!("/api/state?since={seq}&token={token}"),
        &host,
        "",
    );
    let v: serde_json::Value = serde_json::from_str(&body).unwrap();
    let episodes = v["runs"][0]["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 1);
    assert_eq!(episodes[0]["episode"], 3);
    assert!(v["runs"][0].get("meta").is_none());
    let (status, _) = request(addr, "GET", "/api/state?since=x", &host, &hdr);
    assert_eq!(status, 400);
}

#[test]
fn stop_needs_the_token_header_and_our_origin() {
    let m = Monitor::start(options(0)).unwrap();
    let (addr, token) = (m.addr(), token_of(&m));
    let host = format!("127.0.0.1:{}", addr.port());
    let feed = m.add_run("live");
    let flag = m.stop_flag();
    let hdr = format!("{}: {token}\r\n", server::TOKEN_HEADER);

    // The token in the query is not enough for a POST (a form on another page could send it).
    let (status, _) = request(addr, "POST", &format!("/api/stop?token={token}"), &host, "");
    assert_eq!(status, 403);
    assert_eq!(request(addr, "GET", "/api/stop", &host, &hdr).0, 405);
    let evil = format!("{hdr}Origin: http://evil.example\r\n");
    assert_eq!(request(addr, "POST", "/api/stop", &host, &evil).0, 403);
    assert!(!flag.is_requested());

    let ours = format!("{hdr}Origin: http://{host}\r\n");
    let (status, body) = request(addr, "POST", "/api/stop", &host, &ours);
    assert_eq!((status, body.as_str()), (200, r#"{"stopping":true}"#));
    assert!(flag.is_requested() && m.stop_requested());
    let (_, state) = request(addr, "GET", "/api/state", &host, &hdr);
    let v: serde_json::Value = serde_json::from_str(&state).unwrap();
    assert_eq!(v["runs"][0]["meta"]["status"]["state"], "stopping");
    assert_eq!(v["can_stop"], false);

    feed.finish(RunStatus::Finished("interrupted".into()));
    assert_eq!(request(addr, "POST", "/api/stop", &host, &hdr).0, 409);
    m.close(Duration::from_secs(5));
}

#[test]
fn a_busy_port_is_an_error_naming_it() {
    let taken = TcpListener::bind(("127.0.0.1", 0)).unwrap();
    let port = taken.local_addr().unwrap().port();
    let e = Monitor::start(options(port)).err().unwrap();
    assert!(matches!(e, MonitorError::PortInUse { port: p } if p == port));
    let msg = e.to_string();
    assert!(
        msg.contains(&format!("port {port}")) && msg.contains("--port 0"),
        "{msg}"
    );
}

#[test]
fn close_waits_for_an_open_page_to_see_the_end() {
    // No page ever asked: close returns at once.
    let m = Monitor::start(options(0)).unwrap();
    let t = Instant::now();
    m.close(Duration::from_secs(30));
    assert!(t.elapsed() < Duration::from_secs(5));

    // A page that asked earlier: close waits until it has fetched the final state.
    let m = Monitor::start(options(0)).unwrap();
    let (addr, token) = (m.addr(), token_of(&m));
    let host = format!("127.0.0.1:{}", addr.port());
    let hdr = format!("{}: {token}\r\n", server::TOKEN_HEADER);
    let feed = m.add_run("r");
    request(addr, "GET", "/api/state", &host, &hdr);
    feed.finish(RunStatus::Finished("max-episodes".into()));
    let page = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        request(addr, "GET", "/api/state", &host, &hdr).1
    });
    let t = Instant::now();
    m.close(Duration::from_secs(30));
    assert!(t.elapsed() >= Duration::from_millis(250));
    assert!(t.elapsed() < Duration::from_secs(20));
    assert!(page.join().unwrap().contains("max-episodes"));
}

// ---- hostile clients -----------------------------------------------------------------------

/// Sends `bytes` on a new connection (ignoring a reset once the server has answered) and reads
/// the answer's status code, within 10 s.
fn raw(addr: SocketAddr, bytes: &[u8]) -> u16 {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let _ = s.write_all(bytes);
    status_of(&mut s)
}

/// The status code of the answer on `s` (0 when the connection ends without one).
fn status_of(s: &mut TcpStream) -> u16 {
    let mut head = [0u8; 12];
    let mut got = 0;
    while got < head.len() {
        match s.read(&mut head[got..]) {
            Ok(0) | Err(_) => break,
            Ok(n) => got += n,
        }
    }
    std::str::from_utf8(&head[..got])
        .ok()
        .and_then(|h| h.get(9..12))
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

/// Gets the page and presses Stop as the page does, each in a fresh connection; returns how
/// long both took.
fn page_and_stop(m: &Monitor) -> Duration {
    let (addr, token) = (m.addr(), token_of(m));
    let host = format!("127.0.0.1:{}", addr.port());
    let t = Instant::now();
    let (status, page) = request(addr, "GET", &format!("/?token={token}"), &host, "");
    assert_eq!(status, 200);
    assert!(page.contains("Stop training"));
    let hdr = format!(
        "{}: {token}\r\nOrigin: http://{host}\r\n",
        server::TOKEN_HEADER
    );
    assert_eq!(request(addr, "POST", "/api/stop", &host, &hdr).0, 200);
    assert!(m.stop_requested());
    t.elapsed()
}

/// A request line, a header line, the header lines in all or their number past its bound is
/// refused with 414 or 431 as soon as it is (not once the client stops); a malformed head is
/// 400; and 64 MiB sent as one header line without an end is read no further than the bound.
#[test]
fn oversized_and_malformed_heads_are_refused() {
    let m = Monitor::start(options(0)).unwrap();
    let addr = m.addr();
    let _feed = m.add_run("live");
    let host = format!("Host: 127.0.0.1:{}\r\n", addr.port());
    let limits = Limits::default();
    let long = "a".repeat(limits.max_line + 1);
    assert_eq!(
        raw(addr, format!("GET /{long} HTTP/1.1\r\n").as_bytes()),
        414
    );
    // No line end at all: refused all the same.
    assert_eq!(raw(addr, format!("GET /{long}").as_bytes()), 414);
    assert_eq!(
        raw(
            addr,
            format!("GET / HTTP/1.1\r\n{host}X-Long: {long}").as_bytes()
        ),
        431
    );
    let many = "X-Header: 0123456789012345678901234567890123456789\r\n".repeat(400);
    assert_eq!(
        raw(
            addr,
            format!("GET / HTTP/1.1\r\n{host}{many}\r\n").as_bytes()
        ),
        431
    );
    let fields = "X: 1\r\n".repeat(limits.max_headers + 1);
    assert_eq!(
        raw(
            addr,
            format!("GET / HTTP/1.1\r\n{host}{fields}\r\n").as_bytes()
        ),
        431
    );
    assert_eq!(raw(addr, b"\x16\x03\x01 not http\r\n\r\n"), 400);
    assert_eq!(raw(addr, b"GET / HTTP/9.9\r\n\r\n"), 400);

    // The issue's 800 MiB header line, scaled down: the writer is refused long before its end.
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut writer = s.try_clone().unwrap();
    let sender = std::thread::spawn(move || {
        let chunk = vec![b'a'; 64 << 10];
        let mut sent = 0usize;
        if writer.write_all(b"GET / HTTP/1.1\r\nX-Big: ").is_ok() {
            while sent < 64 << 20 && writer.write_all(&chunk).is_ok() {
                sent += chunk.len();
            }
        }
        sent
    });
    assert_eq!(status_of(&mut s), 431);
    drop(s);
    let sent = sender.join().unwrap();
    assert!(
        sent < 64 << 20,
        "the server read a 64 MiB header line to its end"
    );
    let stats = m.server_stats();
    assert_eq!(stats.refused_heads, 8, "{stats:?}");
    // The server is still there.
    assert_eq!(page_and_stop(&m).as_secs(), 0);
}

/// A client that pipelines 200 requests for the largest answer and never reads holds its own
/// connection only: another gets the page and stops the run meanwhile, the stalled one is
/// dropped at its write deadline, and `close` returns at once while another stalls.
#[test]
fn a_client_that_never_reads_delays_no_one() {
    let limits = Limits {
        write_timeout: Duration::from_secs(1),
        ..Limits::default()
    };
    let m = Monitor::start(MonitorOptions {
        limits,
        ..options(0)
    })
    .unwrap();
    let (addr, token) = (m.addr(), token_of(&m));
    // Four runs of 20,000 episodes: a state answer of some 16 MB, far more than the socket
    // buffers of a client that does not read.
    for k in 0..4 {
        let feed = m.add_run(&format!("run {k}"));
        for e in 1..=board::SERIES_CAP as u64 {
            feed.on_episode(&record(e));
        }
    }
    let stall = || {
        let mut s = TcpStream::connect(addr).unwrap();
        let one = format!(
            "GET /api/state?since=0&token={token} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\n\r\n",
            addr.port()
        );
        s.write_all(one.repeat(200).as_bytes()).unwrap();
        s
    };
    let first = stall();
    std::thread::sleep(Duration::from_millis(300));
    let took = page_and_stop(&m);
    assert!(took < Duration::from_millis(500), "{took:?}");
    let deadline = Instant::now() + Duration::from_secs(10);
    while m.server_stats().write_timeouts == 0 {
        assert!(Instant::now() < deadline, "{:?}", m.server_stats());
        std::thread::sleep(Duration::from_millis(50));
    }
    let _second = stall();
    std::thread::sleep(Duration::from_millis(300));
    let t = Instant::now();
    m.close(Duration::from_secs(5));
    assert!(
        t.elapsed() < Duration::from_millis(500),
        "{:?}",
        t.elapsed()
    );
    drop(first);
}

/// With the connections capped (16 here), 40 idle or trickling ones cannot lock a new client
/// out: each new connection closes the oldest one without a complete head; those left are
/// closed at their head deadline.
#[test]
fn idle_and_trickling_connections_cannot_lock_a_client_out() {
    let limits = Limits {
        max_connections: 16,
        head_timeout: Duration::from_secs(1),
        ..Limits::default()
    };
    let m = Monitor::start(MonitorOptions {
        limits,
        ..options(0)
    })
    .unwrap();
    let addr = m.addr();
    let _feed = m.add_run("live");
    let mut idle: Vec<TcpStream> = (0..20).map(|_| TcpStream::connect(addr).unwrap()).collect();
    let trickling: Vec<TcpStream> = (0..20).map(|_| TcpStream::connect(addr).unwrap()).collect();
    let stop_trickling = Arc::new(AtomicBool::new(false));
    let trickler = {
        let stop = stop_trickling.clone();
        std::thread::spawn(move || {
            let mut streams = trickling;
            let head = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ";
            let mut k = 0;
            while !stop.load(Ordering::SeqCst) {
                for s in &mut streams {
                    let _ = s.write(&[head.get(k).copied().unwrap_or(b'a')]);
                }
                k += 1;
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let took = page_and_stop(&m);
    assert!(took < Duration::from_secs(1), "{took:?}");
    let stats = m.server_stats();
    // The 40 and the two of the page and Stop, less the 16 kept (the two may have ended).
    assert!(stats.evicted >= 40 - 16, "{stats:?}");
    assert!(stats.open <= 16, "{stats:?}");
    // The idle ones left are closed at their deadline (their reads end).
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        m.server_stats().head_timeouts >= 1,
        "{:?}",
        m.server_stats()
    );
    for s in &mut idle {
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let mut buf = [0u8; 256];
        // 0 (closed) or an error (reset); never a wait past the timeout.
        let t = Instant::now();
        let _ = s.read(&mut buf);
        assert!(t.elapsed() < Duration::from_secs(4));
    }
    stop_trickling.store(true, Ordering::SeqCst);
    trickler.join().unwrap();
}
