//! monitor › server: the HTTP answers — routes, the token, the `Host` and `Origin` checks. The
//! connections, limits and timeouts are [`super::http`]'s; a request reaches [`answer`] only
//! once its head is complete and within bounds. A state request copies its answer out of the
//! board under the lock and serialises it after releasing it.
//!
//! | route | method | token | answer |
//! |---|---|---|---|
//! | `/?token=T` | GET | query | the page |
//! | `/assets/...` | GET | none (the library and page code, no data) | JS, CSS, licence |
//! | `/api/state?since=N` | GET | `X-Pickplace-Token` header or query | JSON: every change after N |
//! | `/api/stop` | POST | `X-Pickplace-Token` header | sets the stop flag |

use std::borrow::Cow;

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

/// A request head, parsed: its method, its target (path and query) and its header fields.
pub(crate) struct Request<'a> {
    pub method: &'a str,
    pub target: &'a str,
    pub headers: &'a [httparse::Header<'a>],
}

impl Request<'_> {
    /// The value of the first header field `name` (any case), when it is UTF-8.
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|h| h.name.eq_ignore_ascii_case(name))
            .and_then(|h| std::str::from_utf8(h.value).ok())
    }
}

/// An answer: its status, its content type and its body (the page and assets are served from
/// the binary without a copy).
pub(crate) struct Reply {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Cow<'static, [u8]>,
}

impl Reply {
    /// The status line and header fields, ending in the blank line. Every answer is the last
    /// on its connection (`Connection: close`) and says its length.
    pub(crate) fn head(&self) -> Vec<u8> {
        format!(
            "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nConnection: close\r\n\
             Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\n\
             Referrer-Policy: no-referrer\r\nContent-Security-Policy: default-src 'self'; \
             style-src 'self' 'unsafe-inline'; img-src 'self' data:; frame-ancestors 'none'\r\n\r\n",
            self.status,
            reason(self.status),
            self.content_type,
            self.body.len()
        )
        .into_bytes()
    }
}

/// The reason phrase of each status this server sends.
fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        409 => "Conflict",
        414 => "URI Too Long",
        431 => "Request Header Fields Too Large",
        _ => "Error",
    }
}

fn reply(status: u16, content_type: &'static str, body: impl Into<Cow<'static, [u8]>>) -> Reply {
    Reply {
        status,
        content_type,
        body: body.into(),
    }
}

fn asset(content_type: &'static str, body: &'static str) -> Reply {
    reply(200, content_type, body.as_bytes())
}

pub(crate) fn text(status: u16, body: &str) -> Reply {
    reply(
        status,
        "text/plain; charset=utf-8",
        body.as_bytes().to_vec(),
    )
}

fn json(body: Vec<u8>) -> Reply {
    reply(200, "application/json", body)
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

/// The answer to a complete, well-formed request head.
pub(crate) fn answer(request: &Request<'_>, ctx: &Context) -> Reply {
    if !host_ok(request.header("Host"), ctx.port) {
        return text(
            403,
            "refused: the Host header does not name this local server",
        );
    }
    let url = request.target;
    let path = url.split('?').next().unwrap_or_default();
    let token_ok = |t: Option<&str>| t.is_some_and(|t| same(t, &ctx.token));
    let api_token = request.header(TOKEN_HEADER).or_else(|| query(url, "token"));
    match (request.method, path) {
        ("GET", "/" | "/index.html") => {
            if token_ok(query(url, "token")) {
                asset("text/html; charset=utf-8", PAGE)
            } else {
                text(
                    403,
                    "missing or wrong token: open the exact URL pickplace printed \
                     (http://127.0.0.1:PORT/?token=...)",
                )
            }
        }
        ("GET", "/assets/page.js") => asset("text/javascript", PAGE_JS),
        ("GET", "/assets/page.css") => asset("text/css", PAGE_CSS),
        ("GET", "/assets/uPlot.iife.min.js") => asset("text/javascript", UPLOT_JS),
        ("GET", "/assets/uPlot.min.css") => asset("text/css", UPLOT_CSS),
        ("GET", "/assets/uPlot-LICENSE") => asset("text/plain; charset=utf-8", UPLOT_LICENSE),
        ("GET", "/api/state") => {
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
        ("POST", "/api/stop") => {
            if !token_ok(request.header(TOKEN_HEADER)) {
                return text(403, "missing or wrong token");
            }
            if !origin_ok(request.header("Origin"), ctx.port) {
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
