//! monitor › server: the HTTP side — routes, the token, the `Host` and `Origin` checks — on
//! its own thread. A state request copies its answer out of the board under the lock and
//! serialises and writes it after releasing it.
//!
//! | route | method | token | answer |
//! |---|---|---|---|
//! | `/?token=T` | GET | query | the page |
//! | `/assets/...` | GET | none (the library and page code, no data) | JS, CSS, licence |
//! | `/api/state?since=N` | GET | `X-Pickplace-Token` header or query | JSON: every change after N |
//! | `/api/stop` | POST | `X-Pickplace-Token` header | sets the stop flag |

use tiny_http::{Header, Method, Request, Response};

use super::{SharedBoard, lock};
use crate::train::StopFlag;

/// The header the page sends its token in. A custom header also means a cross-origin page
/// cannot send the request without a CORS preflight, which this server never grants.
pub(crate) const TOKEN_HEADER: &str = "X-Pickplace-Token";

const PAGE: &str = include_str!("page.html");
const PAGE_JS: &str = include_str!("page.js");
const PAGE_CSS: &str = include_str!("page.css");
const UPLOT_JS: &str = include_str!("assets/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("assets/uPlot.min.css");
const UPLOT_LICENSE: &str = include_str!("assets/uPlot-LICENSE");

pub(crate) struct Context {
    pub board: SharedBoard,
    pub stop: StopFlag,
    pub port: u16,
    pub token: String,
}

/// Answers requests until the server is unblocked.
pub(crate) fn serve(server: &tiny_http::Server, ctx: &Context) {
    for request in server.incoming_requests() {
        let reply = answer(&request, ctx);
        // A page that went away mid-answer is no concern of the run.
        let _ = request.respond(reply);
    }
}

type Reply = Response<std::io::Cursor<Vec<u8>>>;

fn header(name: &str, value: &str) -> Header {
    Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("ASCII header")
}

fn reply(status: u16, content_type: &str, body: impl Into<Vec<u8>>) -> Reply {
    // Every body is in memory: send its length rather than chunks.
    Response::from_data(body.into())
        .with_chunked_threshold(usize::MAX)
        .with_status_code(status)
        .with_header(header("Content-Type", content_type))
        .with_header(header("Cache-Control", "no-store"))
        .with_header(header("X-Content-Type-Options", "nosniff"))
        .with_header(header("Referrer-Policy", "no-referrer"))
        .with_header(header(
            "Content-Security-Policy",
            "default-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; \
             frame-ancestors 'none'",
        ))
}

fn text(status: u16, body: &str) -> Reply {
    reply(status, "text/plain; charset=utf-8", body)
}

fn json(body: Vec<u8>) -> Reply {
    reply(200, "application/json", body)
}

fn header_value<'a>(request: &'a Request, name: &str) -> Option<&'a str> {
    request
        .headers()
        .iter()
        .find(|h| h.field.as_str().as_str().eq_ignore_ascii_case(name))
        .map(|h| h.value.as_str())
}

/// The value of `key` in the URL's query string.
fn query<'a>(url: &'a str, key: &str) -> Option<&'a str> {
    let (_, q) = url.split_once('?')?;
    q.split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .map(|(_, v)| v)
}

/// Equal strings, compared in time independent of where they differ.
fn same(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

/// `Host` must name this server as the browser reached it (127.0.0.1 or localhost on our
/// port): a page on another origin that rebinds its DNS name to 127.0.0.1 still sends its own.
pub(crate) fn host_ok(host: Option<&str>, port: u16) -> bool {
    host.is_some_and(|h| {
        let h = h.to_ascii_lowercase();
        h == format!("127.0.0.1:{port}") || h == format!("localhost:{port}")
    })
}

/// `Origin`, when a browser sends one, must be this server.
pub(crate) fn origin_ok(origin: Option<&str>, port: u16) -> bool {
    origin.is_none_or(|o| {
        let o = o.to_ascii_lowercase();
        o == format!("http://127.0.0.1:{port}") || o == format!("http://localhost:{port}")
    })
}

fn answer(request: &Request, ctx: &Context) -> Reply {
    if !host_ok(header_value(request, "Host"), ctx.port) {
        return text(
            403,
            "refused: the Host header does not name this local server",
        );
    }
    let url = request.url();
    let path = url.split('?').next().unwrap_or_default();
    let token_ok = |t: Option<&str>| t.is_some_and(|t| same(t, &ctx.token));
    let api_token = header_value(request, TOKEN_HEADER).or_else(|| query(url, "token"));
    match (request.method(), path) {
        (Method::Get, "/" | "/index.html") => {
            if token_ok(query(url, "token")) {
                reply(200, "text/html; charset=utf-8", PAGE)
            } else {
                text(
                    403,
                    "missing or wrong token: open the exact URL pickplace printed \
                     (http://127.0.0.1:PORT/?token=...)",
                )
            }
        }
        (Method::Get, "/assets/page.js") => reply(200, "text/javascript", PAGE_JS),
        (Method::Get, "/assets/page.css") => reply(200, "text/css", PAGE_CSS),
        (Method::Get, "/assets/uPlot.iife.min.js") => reply(200, "text/javascript", UPLOT_JS),
        (Method::Get, "/assets/uPlot.min.css") => reply(200, "text/css", UPLOT_CSS),
        (Method::Get, "/assets/uPlot-LICENSE") => text(200, UPLOT_LICENSE),
        (Method::Get, "/api/state") => {
            if !token_ok(api_token) {
                return text(403, "missing or wrong token");
            }
            let since = match query(url, "since").map(str::parse::<u64>) {
                None => 0,
                Some(Ok(n)) => n,
                Some(Err(_)) => return text(400, "since must be a whole number"),
            };
            let snapshot = lock(&ctx.board).snapshot(since);
            json(serde_json::to_vec(&snapshot).expect("the board serialises"))
        }
        (Method::Post, "/api/stop") => {
            if !token_ok(header_value(request, TOKEN_HEADER)) {
                return text(403, "missing or wrong token");
            }
            if !origin_ok(header_value(request, "Origin"), ctx.port) {
                return text(403, "refused: the request comes from another origin");
            }
            let mut board = lock(&ctx.board);
            if !board.any_live() {
                return text(409, "no run is training");
            }
            board.request_stop();
            ctx.stop.request();
            json(br#"{"stopping":true}"#.to_vec())
        }
        (_, "/" | "/index.html" | "/api/state" | "/api/stop") => text(405, "method not allowed"),
        _ => text(404, "not found"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_this_server_is_a_good_host_or_origin() {
        assert!(host_ok(Some("127.0.0.1:8123"), 8123));
        assert!(host_ok(Some("LOCALHOST:8123"), 8123));
        assert!(!host_ok(Some("127.0.0.1:8124"), 8123));
        assert!(!host_ok(Some("evil.example:8123"), 8123));
        assert!(!host_ok(Some("127.0.0.1"), 8123));
        assert!(!host_ok(None, 8123));
        assert!(origin_ok(None, 8123));
        assert!(origin_ok(Some("http://127.0.0.1:8123"), 8123));
        assert!(!origin_ok(Some("http://evil.example"), 8123));
        assert!(!origin_ok(Some("null"), 8123));
    }

    #[test]
    fn queries_and_tokens_are_read_exactly() {
        assert_eq!(query("/api/state?token=ab&since=12", "since"), Some("12"));
        assert_eq!(query("/api/state?token=ab&since=12", "token"), Some("ab"));
        assert_eq!(query("/api/state", "since"), None);
        assert_eq!(query("/?tokenx=1", "token"), None);
        assert!(same("abc", "abc"));
        assert!(!same("abc", "abd") && !same("abc", "ab") && !same("", "a"));
    }
}
