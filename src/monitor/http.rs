//! monitor › http: the connections — one thread running one event loop over non-blocking
//! sockets (`mio`: epoll on Linux), request heads read with `httparse`, and every resource a
//! client can hold bounded in size and in time.
//!
//! Why this design and not a thread per connection or a blocking server (as `tiny_http` was):
//! a monitor has one or two real clients, so one thread is enough to serve them, and with it
//! nothing a client does can block anything else. `tiny_http` gives a thread to each
//! connection and writes answers blocking on the one thread that takes requests, with no
//! bound on a header line and no way to time a write out; `hyper` would bring an async
//! runtime (tokio) and still leave the connection cap, the head deadline and the write
//! deadline to be built around it. `mio` (the event loop under tokio) and `httparse` (the
//! parser under hyper) are the widely used, well-kept pieces those are built from, and with
//! them every bound below is a few lines of this module; `socket2` makes the listening socket
//! with a larger backlog than std's. No read or write ever waits on a client: a
//! client that never reads holds only its own connection until its write deadline, and the
//! loop wakes for the next event, the next deadline or [`Monitor::close`](super::Monitor::close)
//! (through a `mio::Waker`), whichever comes first. The guarantees, with the numbers of
//! [`Limits::default`]:
//!
//! - **Bounded memory per connection.** A request head is read into a buffer that never grows
//!   past one request line (8 KiB, else `414 URI Too Long`) and 16 KiB of header lines (each at
//!   most 8 KiB, at most 64 of them, else `431 Request Header Fields Too Large`), plus one read
//!   of 4 KiB. Answers are the binary's own bytes (page, assets: not copied) or the JSON of the
//!   board (bounded by its series caps). Bytes after the head (pipelined requests, a body) are
//!   never buffered: after its answer a connection is half-closed and what it still sends is
//!   read and thrown away, 64 KiB at most, for a second at most (a lingering close, so the
//!   client gets the whole answer rather than a reset).
//! - **Bounded connections.** At most 256 are open. A new one past the cap closes the oldest
//!   connection that has not completed its request head (else the oldest of all), so idle or
//!   trickling clients can never lock a real one out: its head arrives in its first packet.
//! - **Bounded time.** A request head must be complete 5 s after the connection was accepted
//!   (idle connections, slowloris), else `408` is tried once and the connection closed; an
//!   answer must be taken by the client within 5 s of when it started, else the connection is
//!   dropped; the lingering close lasts 1 s at most.
//! - **One answer a connection.** Every answer says `Connection: close`: the page makes one
//!   request at a time, so keep-alive and pipelining buy nothing and would let one client queue
//!   work; pipelined requests after the first are ignored.
//! - **The loop never ends on a client's account.** A failed `accept` (out of descriptors, out
//!   of memory) is counted on the board ([`ServerStats`](super::board::ServerStats)); when
//!   descriptors ran out it closes the oldest incomplete connection and tries again at once,
//!   otherwise it is retried 100 ms later; a failed `poll` is counted and retried. Only
//!   `close` ends the loop.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{self, IoSlice, Read, Write};
use std::net::Shutdown;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use mio::net::{TcpListener, TcpStream};
use mio::{Events, Interest, Poll, Token};

use super::board::ServerStats;
use super::lock;
use super::server::{self, Context, Reply, Request};

/// The listening socket's token.
pub(crate) const LISTENER: Token = Token(0);
/// The waker's token ([`super::Monitor::close`] wakes the loop through it).
pub(crate) const WAKER: Token = Token(1);
/// Connections get tokens from here on, in the order they were accepted.
const FIRST_CONNECTION: usize = 2;
/// Wait before retrying a failed `accept` or `poll`.
const RETRY: Duration = Duration::from_millis(100);
/// Most connections accepted in one turn of the loop before the others' events are handled.
const ACCEPTS_PER_TURN: usize = 64;
/// Bytes read from a socket at a time.
const READ_CHUNK: usize = 4096;
/// Connections the kernel queues for `accept` (std's and mio's 128 fill within milliseconds
/// when a flood of connections meets a loop sharing the CPU with training; the kernel caps it
/// at `net.core.somaxconn`).
const BACKLOG: i32 = 1024;

/// A non-blocking listening socket on `addr` with a backlog of [`BACKLOG`] (`SO_REUSEADDR`, as
/// mio sets it: a port whose earlier connections linger can be listened on again at once; a
/// port another socket listens on is still refused).
pub(crate) fn listen(addr: std::net::SocketAddr) -> io::Result<TcpListener> {
    use socket2::{Domain, Protocol, Socket, Type};
    let socket = Socket::new(Domain::for_address(addr), Type::STREAM, Some(Protocol::TCP))?;
    socket.set_reuse_address(true)?;
    socket.bind(&addr.into())?;
    socket.listen(BACKLOG)?;
    socket.set_nonblocking(true)?;
    Ok(TcpListener::from_std(socket.into()))
}

/// The server's bounds: how many connections, how long a request head may be, and how long a
/// client may take to send it or to read its answer.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Most connections open at once (256); past it the oldest one without a complete request
    /// head is closed to make room.
    pub max_connections: usize,
    /// Longest request line, and longest header line, in bytes (8 KiB, nginx's default for
    /// one line): past it the request line is answered 414, a header line 431.
    pub max_line: usize,
    /// Most bytes of header lines after the request line (16 KiB): past it, 431.
    pub max_header_bytes: usize,
    /// Most header fields (64): past it, 431.
    pub max_headers: usize,
    /// Time from accepting a connection to its complete request head (5 s), idle or slow.
    pub head_timeout: Duration,
    /// Time a client has to take its whole answer (5 s) before the connection is dropped.
    pub write_timeout: Duration,
    /// Time after an answer during which what the client still sends is read and discarded
    /// before closing (1 s), so it gets the answer rather than a reset.
    pub linger: Duration,
    /// Most bytes discarded during that time (64 KiB).
    pub max_discard: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_connections: 256,
            max_line: 8 << 10,
            max_header_bytes: 16 << 10,
            max_headers: 64,
            head_timeout: Duration::from_secs(5),
            write_timeout: Duration::from_secs(5),
            linger: Duration::from_secs(1),
            max_discard: 64 << 10,
        }
    }
}

/// What a request head read so far amounts to.
#[derive(Debug, PartialEq)]
pub(crate) enum Head {
    /// Not complete yet, and within bounds.
    More,
    /// Complete: its length in bytes (up to and including the blank line).
    Complete(usize),
    /// Refused with this status (400, 414 or 431).
    Refuse(u16),
}

/// A request head being read: its bytes and how far they have been scanned for line ends, so
/// each byte is looked at once however slowly it arrives.
#[derive(Debug, Default)]
pub(crate) struct HeadReader {
    buf: Vec<u8>,
    scanned: usize,
    line_start: usize,
    /// Where the header lines start (after the request line), once it has ended.
    headers_start: Option<usize>,
}

impl HeadReader {
    /// Adds `bytes` and says where the head stands.
    pub(crate) fn push(&mut self, bytes: &[u8], limits: &Limits) -> Head {
        self.buf.extend_from_slice(bytes);
        while self.scanned < self.buf.len() {
            let i = self.scanned;
            self.scanned += 1;
            if self.buf[i] != b'\n' {
                continue;
            }
            let mut len = i - self.line_start;
            if len > 0 && self.buf[i - 1] == b'\r' {
                len -= 1;
            }
            match self.headers_start {
                // Blank lines before the request line are ignored (RFC 9112, 2.2), within a
                // line's bound.
                None if len == 0 => {}
                None if len > limits.max_line => return Head::Refuse(414),
                None => self.headers_start = Some(i + 1),
                Some(_) if len == 0 => return Head::Complete(i + 1),
                Some(_) if len > limits.max_line => return Head::Refuse(431),
                Some(_) => {}
            }
            self.line_start = i + 1;
        }
        let partial = self.buf.len() - self.line_start;
        match self.headers_start {
            None if self.line_start > limits.max_line => Head::Refuse(400),
            None if partial > limits.max_line => Head::Refuse(414),
            None => Head::More,
            Some(_) if partial > limits.max_line => Head::Refuse(431),
            Some(start) if self.buf.len() - start > limits.max_header_bytes => Head::Refuse(431),
            Some(_) => Head::More,
        }
    }

    /// The head's bytes.
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.buf
    }
}

/// The answer to the complete head `bytes`: parsed by httparse (a malformed head is 400, too
/// many header fields 431), then routed by [`server::answer`].
pub(crate) fn answer_head(bytes: &[u8], limits: &Limits, ctx: &Context) -> Reply {
    let mut fields = vec![httparse::EMPTY_HEADER; limits.max_headers];
    let mut request = httparse::Request::new(&mut fields);
    match request.parse(bytes) {
        Ok(httparse::Status::Complete(_)) => {}
        Ok(httparse::Status::Partial) => return server::text(400, "incomplete request head"),
        Err(httparse::Error::TooManyHeaders) => {
            return server::text(431, "too many header fields");
        }
        Err(e) => return server::text(400, &format!("malformed request head: {e}")),
    }
    let (Some(method), Some(target)) = (request.method, request.path) else {
        return server::text(400, "malformed request head");
    };
    server::answer(
        &Request {
            method,
            target,
            headers: request.headers,
        },
        ctx,
    )
}

/// The text of a refused head's answer.
fn refusal(status: u16, limits: &Limits) -> Reply {
    match status {
        414 => server::text(
            414,
            &format!("request line longer than {} bytes", limits.max_line),
        ),
        431 => server::text(
            431,
            &format!(
                "header lines too long (each at most {} bytes, {} in all, {} fields)",
                limits.max_line, limits.max_header_bytes, limits.max_headers
            ),
        ),
        _ => server::text(400, "malformed request head"),
    }
}

/// An answer being written: its head, then its body, from `sent` on.
struct Outgoing {
    head: Vec<u8>,
    body: Cow<'static, [u8]>,
    sent: usize,
}

impl Outgoing {
    fn new(reply: Reply) -> Outgoing {
        Outgoing {
            head: reply.head(),
            body: reply.body,
            sent: 0,
        }
    }

    /// Writes what the socket takes now: `Ok(true)` once all is sent.
    fn write_to(&mut self, stream: &mut TcpStream) -> io::Result<bool> {
        loop {
            let total = self.head.len() + self.body.len();
            if self.sent >= total {
                return Ok(true);
            }
            let written = if self.sent < self.head.len() {
                stream.write_vectored(&[
                    IoSlice::new(&self.head[self.sent..]),
                    IoSlice::new(&self.body),
                ])
            } else {
                stream.write(&self.body[self.sent - self.head.len()..])
            };
            match written {
                Ok(0) => return Err(io::ErrorKind::WriteZero.into()),
                Ok(n) => self.sent += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(false),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
}

/// Where a connection stands.
enum Phase {
    /// Reading its request head.
    Head(HeadReader),
    /// Writing its answer.
    Answer(Outgoing),
    /// Answered and half-closed: discarding what it still sends until it closes.
    Linger { discarded: usize },
}

struct Connection {
    stream: TcpStream,
    phase: Phase,
    /// When the current phase must have ended.
    deadline: Instant,
}

/// What became of a connection after its events.
enum Next {
    Keep,
    Close,
}

/// The event loop and what it holds.
struct Server<'a> {
    poll: Poll,
    listener: TcpListener,
    ctx: &'a Context,
    limits: &'a Limits,
    connections: BTreeMap<usize, Connection>,
    next_token: usize,
    /// When to try `accept` again after a failure (or after a full turn of accepts).
    accept_again: Option<Instant>,
    stats: ServerStats,
    published: ServerStats,
}

/// Serves on `listener` until `quit` is raised (and the loop woken through [`WAKER`]).
pub(crate) fn serve(
    poll: Poll,
    mut listener: TcpListener,
    ctx: &Context,
    limits: &Limits,
    quit: &Arc<AtomicBool>,
) {
    if let Err(e) = poll
        .registry()
        .register(&mut listener, LISTENER, Interest::READABLE)
    {
        let mut board = lock(&ctx.board);
        board.server.last_error = Some(format!("cannot watch the listening socket: {e}"));
        return;
    }
    let mut server = Server {
        poll,
        listener,
        ctx,
        limits,
        connections: BTreeMap::new(),
        next_token: FIRST_CONNECTION,
        accept_again: None,
        stats: ServerStats::default(),
        published: ServerStats::default(),
    };
    let mut events = Events::with_capacity(1024);
    while !quit.load(Ordering::SeqCst) {
        let timeout = server
            .next_deadline()
            .map(|t| t.saturating_duration_since(Instant::now()));
        if let Err(e) = server.poll.poll(&mut events, timeout) {
            if e.kind() != io::ErrorKind::Interrupted {
                server.stats.last_error = Some(format!("poll failed: {e}"));
                server.publish();
                std::thread::sleep(RETRY);
            }
            continue;
        }
        if quit.load(Ordering::SeqCst) {
            break;
        }
        for event in events.iter() {
            match event.token() {
                LISTENER => server.accept(),
                WAKER => {}
                Token(id) => server.handle(id),
            }
        }
        if server.accept_again.is_some_and(|t| Instant::now() >= t) {
            server.accept();
        }
        server.expire();
        server.publish();
    }
}

impl Server<'_> {
    /// The nearest deadline: a connection's, or the next `accept` retry.
    fn next_deadline(&self) -> Option<Instant> {
        self.connections
            .values()
            .map(|c| c.deadline)
            .chain(self.accept_again)
            .min()
    }

    /// Copies the counters onto the board when they changed.
    fn publish(&mut self) {
        self.stats.open = self.connections.len();
        if self.stats != self.published {
            lock(&self.ctx.board).server = self.stats.clone();
            self.published = self.stats.clone();
        }
    }

    /// Accepts what is waiting, up to [`ACCEPTS_PER_TURN`] (the rest at the next turn).
    fn accept(&mut self) {
        self.accept_again = None;
        for _ in 0..ACCEPTS_PER_TURN {
            match self.listener.accept() {
                Ok((stream, _)) => self.open(stream),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::Interrupted | io::ErrorKind::ConnectionAborted
                    ) => {}
                Err(e) => {
                    self.stats.accept_errors += 1;
                    self.stats.last_error = Some(format!("accept failed: {e}"));
                    // Out of descriptors (EMFILE, ENFILE): free one and try again at once, so
                    // the connections waiting are taken in (the oldest incomplete ones giving
                    // way) rather than one per retry.
                    if matches!(e.raw_os_error(), Some(23 | 24)) && self.evict() {
                        continue;
                    }
                    self.accept_again = Some(Instant::now() + RETRY);
                    return;
                }
            }
        }
        // More may be waiting: the listener will not be reported again until a new one comes.
        self.accept_again = Some(Instant::now());
    }

    /// Takes a new connection in, making room first when the cap is reached.
    fn open(&mut self, mut stream: TcpStream) {
        self.stats.accepted += 1;
        while self.connections.len() >= self.limits.max_connections.max(1) && self.evict() {}
        let id = self.next_token;
        self.next_token += 1;
        if let Err(e) = self
            .poll
            .registry()
            .register(&mut stream, Token(id), Interest::READABLE)
        {
            self.stats.last_error = Some(format!("cannot watch a connection: {e}"));
            return;
        }
        self.connections.insert(
            id,
            Connection {
                stream,
                phase: Phase::Head(HeadReader::default()),
                deadline: Instant::now() + self.limits.head_timeout,
            },
        );
        // Its head may have arrived with it.
        self.handle(id);
    }

    /// Closes the oldest connection without a complete request head, else the oldest of all;
    /// `false` when there is none.
    fn evict(&mut self) -> bool {
        let victim = self
            .connections
            .iter()
            .find(|(_, c)| matches!(c.phase, Phase::Head(_)))
            .or_else(|| self.connections.iter().next())
            .map(|(id, _)| *id);
        if let Some(id) = victim {
            self.stats.evicted += 1;
            self.close(id);
        }
        victim.is_some()
    }

    fn close(&mut self, id: usize) {
        if let Some(mut c) = self.connections.remove(&id) {
            let _ = self.poll.registry().deregister(&mut c.stream);
        }
    }

    /// Does what connection `id`'s phase can do now (read, answer, write, discard).
    fn handle(&mut self, id: usize) {
        let next = match self.connections.get_mut(&id) {
            None => return,
            Some(c) => match c.phase {
                Phase::Head(_) => self.read_head(id),
                Phase::Answer(_) => self.write(id),
                Phase::Linger { .. } => discard(c, self.limits),
            },
        };
        if let Next::Close = next {
            self.close(id);
        }
    }

    /// Reads what has come of the head; once it is complete (or refused), answers it.
    fn read_head(&mut self, id: usize) -> Next {
        let Some(c) = self.connections.get_mut(&id) else {
            return Next::Close;
        };
        let Phase::Head(reader) = &mut c.phase else {
            return Next::Keep;
        };
        let mut chunk = [0u8; READ_CHUNK];
        let verdict = loop {
            match c.stream.read(&mut chunk) {
                Ok(0) => return Next::Close,
                Ok(n) => match reader.push(&chunk[..n], self.limits) {
                    Head::More => {}
                    done => break done,
                },
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Next::Keep,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return Next::Close,
            }
        };
        let reply = match verdict {
            Head::Complete(n) => answer_head(&reader.bytes()[..n], self.limits, self.ctx),
            Head::Refuse(status) => refusal(status, self.limits),
            Head::More => unreachable!("the loop breaks on a verdict"),
        };
        if matches!(reply.status, 400 | 414 | 431) {
            self.stats.refused_heads += 1;
        }
        self.stats.answered += 1;
        c.phase = Phase::Answer(Outgoing::new(reply));
        c.deadline = Instant::now() + self.limits.write_timeout;
        if self
            .poll
            .registry()
            .reregister(&mut c.stream, Token(id), Interest::WRITABLE)
            .is_err()
        {
            return Next::Close;
        }
        self.write(id)
    }

    /// Writes what the client takes of its answer; once all is sent, half-closes and lingers.
    fn write(&mut self, id: usize) -> Next {
        let Some(c) = self.connections.get_mut(&id) else {
            return Next::Close;
        };
        let Phase::Answer(out) = &mut c.phase else {
            return Next::Keep;
        };
        match out.write_to(&mut c.stream) {
            Ok(false) => Next::Keep,
            Err(_) => Next::Close,
            Ok(true) => {
                let _ = c.stream.shutdown(Shutdown::Write);
                c.phase = Phase::Linger { discarded: 0 };
                c.deadline = Instant::now() + self.limits.linger;
                if self
                    .poll
                    .registry()
                    .reregister(&mut c.stream, Token(id), Interest::READABLE)
                    .is_err()
                {
                    return Next::Close;
                }
                discard(c, self.limits)
            }
        }
    }

    /// Ends every connection past its deadline: a late head gets one try at a 408.
    fn expire(&mut self) {
        let now = Instant::now();
        let late: Vec<usize> = self
            .connections
            .iter()
            .filter(|(_, c)| c.deadline <= now)
            .map(|(id, _)| *id)
            .collect();
        for id in late {
            if let Some(c) = self.connections.get_mut(&id) {
                match c.phase {
                    Phase::Head(_) => {
                        self.stats.head_timeouts += 1;
                        let head = server::text(408, "the request head took too long").head();
                        let _ = c.stream.write(&head);
                    }
                    Phase::Answer(_) => self.stats.write_timeouts += 1,
                    Phase::Linger { .. } => {}
                }
            }
            self.close(id);
        }
    }
}

/// Reads and discards what a lingering connection sends: closes it at its end, on an error,
/// or past [`Limits::max_discard`].
fn discard(c: &mut Connection, limits: &Limits) -> Next {
    let Phase::Linger { discarded } = &mut c.phase else {
        return Next::Keep;
    };
    let mut chunk = [0u8; READ_CHUNK];
    loop {
        match c.stream.read(&mut chunk) {
            Ok(0) => return Next::Close,
            Ok(n) => {
                *discarded += n;
                if *discarded > limits.max_discard {
                    return Next::Close;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Next::Keep,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(_) => return Next::Close,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> Limits {
        Limits {
            max_line: 32,
            max_header_bytes: 64,
            ..Limits::default()
        }
    }

    fn feed(parts: &[&[u8]]) -> Head {
        let mut r = HeadReader::default();
        let mut last = Head::More;
        for p in parts {
            last = r.push(p, &small());
            if last != Head::More {
                break;
            }
        }
        last
    }

    #[test]
    fn a_head_completes_at_its_blank_line_however_it_is_split() {
        let head = b"GET / HTTP/1.1\r\nHost: a\r\n\r\nGET /next";
        let whole = feed(&[head]);
        assert_eq!(whole, Head::Complete(27));
        let bytes: Vec<&[u8]> = head.chunks(1).collect();
        assert_eq!(feed(&bytes), Head::Complete(27));
        // Bare line feeds, and blank lines before the request line.
        assert_eq!(
            feed(&[b"\r\n\nGET / HTTP/1.1\nHost: a\n\n"]),
            Head::Complete(27)
        );
        assert_eq!(feed(&[b"GET / HTTP/1.1\r\nHost: a\r\n"]), Head::More);
    }

    #[test]
    fn long_lines_and_long_heads_are_refused_as_soon_as_they_are_too_long() {
        let long = [b'a'; 40];
        // A request line without an end, or ended too late: 414.
        assert_eq!(feed(&[b"GET /", &long]), Head::Refuse(414));
        assert_eq!(
            feed(&[b"GET /", &long, b" HTTP/1.1\r\n"]),
            Head::Refuse(414)
        );
        // A header line too long, ended or not: 431.
        assert_eq!(feed(&[b"GET / HTTP/1.1\r\nX: ", &long]), Head::Refuse(431));
        // Many short header lines past the total: 431.
        let many = b"X: 0123456789\r\n".repeat(5);
        assert_eq!(feed(&[b"GET / HTTP/1.1\r\n", &many]), Head::Refuse(431));
        // Endless blank lines before any request: 400.
        assert_eq!(feed(&[&[b'\n'; 40]]), Head::Refuse(400));
        // Exactly at the bounds: fine.
        let line = format!("GET /{} HTTP/1.1\r\n", "a".repeat(32 - 14));
        assert_eq!(line.len(), 34);
        assert_eq!(feed(&[line.as_bytes(), b"\r\n"]), Head::Complete(36));
    }

    #[test]
    fn the_reader_holds_at_most_a_head_and_one_read() {
        let limits = Limits::default();
        let mut r = HeadReader::default();
        let chunk = [b'a'; READ_CHUNK];
        r.push(b"GET / HTTP/1.1\r\nX-Big: ", &limits);
        let mut verdict = Head::More;
        for _ in 0..100_000 {
            verdict = r.push(&chunk, &limits);
            if verdict != Head::More {
                break;
            }
        }
        assert_eq!(verdict, Head::Refuse(431));
        assert!(r.bytes().len() <= limits.max_line + READ_CHUNK + 64);
    }
}
