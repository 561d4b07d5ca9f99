//! The monitor's server end to end over real sockets: token, Host and Origin checks, the state
//! API, the Stop button's request, and a busy port.

use std::io::{Read as _, Write as _};
use std::net::TcpStream;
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
