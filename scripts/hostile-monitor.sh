#!/usr/bin/env bash
# The monitor's adversarial campaign, at the scale of the issue that found its defects, against
# live runs on 127.0.0.1 only (every loop is bounded in count and time):
#
# 1. `cargo test --release --test monitor hostile_clients_at_scale -- --ignored`: 10,073 idle
#    and 2,000 trickling (slowloris) connections, a client pipelining 200 requests without
#    reading and an 800 MiB header line against `pickplace train --monitor`; a second client
#    must get the page and stop the run within 2 s, the process must exit within 2 s of its
#    summary and must not grow. Counts: PICKPLACE_HOSTILE_IDLE, PICKPLACE_HOSTILE_TRICKLERS,
#    PICKPLACE_HOSTILE_HEADER_MIB, PICKPLACE_HOSTILE_SOAK_S (scaled to the descriptor limit).
# 2. The issue's reader that never reads, exactly: a socket with a 2 KiB receive buffer (which
#    Rust's std cannot set, hence Python's stdlib here) pipelining 200 requests for
#    /assets/uPlot.iife.min.js; the page and Stop must still answer and the process exit on
#    time, while that client stays connected.
#
# The hostile requests are tests/fixtures/hostile/*.http. PICKPLACE_BIN names the binary to
# attack in part 2 (default: the one built here), e.g. an older build for a before/after.
set -euo pipefail
cd "$(dirname "$0")/.."

target="${CARGO_TARGET_DIR:-$PWD/target}"
echo "== part 1: the Rust campaign at scale"
cargo test --release --test monitor hostile_clients_at_scale -- --ignored --nocapture
cargo build --release --bin pickplace
export PICKPLACE_BIN="${PICKPLACE_BIN:-$target/release/pickplace}"

echo "== part 2: a 2 KiB receive buffer that never reads ($PICKPLACE_BIN)"
python3 - <<'EOF'
import json, os, re, signal, socket, subprocess, tempfile, threading, time

BIN = os.environ["PICKPLACE_BIN"]
FIXTURES = os.path.join("tests", "fixtures", "hostile")
out = tempfile.mkdtemp(prefix="pickplace-hostile-")
proc = subprocess.Popen(
    [BIN, "train", "--preset", "lesson-2obj-her", "--monitor", "--port", "0", "--holdout", "0",
     "--quiet", "--out", os.path.join(out, "run")],
    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
lines = []
def read(stream):
    for line in stream:
        lines.append((time.monotonic(), line))
for s in (proc.stdout, proc.stderr):
    threading.Thread(target=read, args=(s,), daemon=True).start()

def wait_line(what, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for t, l in list(lines):
            if what in l:
                return t, l
        time.sleep(0.01)
    raise SystemExit(f"no {what!r} within {timeout} s: {''.join(l for _, l in lines)}")

def rss_kib():
    with open(f"/proc/{proc.pid}/status") as f:
        return int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1))

def ask(method, target, timeout=2.0):
    t = time.monotonic()
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as c:
        c.settimeout(timeout)
        host = f"127.0.0.1:{port}"
        c.sendall((f"{method} {target} HTTP/1.1\r\nHost: {host}\r\nOrigin: http://{host}\r\n"
                   f"X-Pickplace-Token: {token}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
                  .encode())
        raw = b""
        while True:
            try:
                chunk = c.recv(65536)
            except socket.timeout:
                return 0, b"", time.monotonic() - t
            if not chunk:
                break
            raw += chunk
    status = int(raw[9:12]) if raw[:5] == b"HTTP/" else 0
    return status, raw.partition(b"\r\n\r\n")[2], time.monotonic() - t

try:
    _, line = wait_line("monitor: http://127.0.0.1:", 120)
    port, token = re.search(r"127\.0\.0\.1:(\d+)/\?token=([0-9a-f]+)", line).groups()
    port = int(port)
    while b'"episode":' not in ask("GET", "/api/state?since=0")[1]:
        time.sleep(0.05)
    before = rss_kib()
    with open(os.path.join(FIXTURES, "pipelined-asset.http")) as f:
        one = f.read().replace("\n", "\r\n").replace("{PORT}", str(port)).encode()
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    stalled.connect(("127.0.0.1", port))
    stalled.settimeout(5)
    try:
        stalled.sendall(one * 200)
    except OSError as e:
        print(f"pipelining stopped: {e}")
    time.sleep(2)
    page = ask("GET", f"/?token={token}")
    stop = ask("POST", "/api/stop")
    during = rss_kib()
    print(f"page: {page[0]} in {page[2] * 1000:.1f} ms; stop: {stop[0]} {stop[1].decode()} in "
          f"{stop[2] * 1000:.1f} ms; memory {before} KiB before, {during} KiB with the client")
    t_summary, _ = wait_line("run folder:", 120)
    try:
        code = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        code = None
    exited = time.monotonic()
    print(f"exit {code}, {exited - t_summary:.2f} s after the summary, the client still connected")
    stalled.close()
    ok = page[0] == 200 and stop[0] == 200 and code == 130 and exited - t_summary < 2
    print("part 2:", "passed" if ok else "FAILED")
    raise SystemExit(0 if ok else 1)
finally:
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    subprocess.run(["rm", "-rf", out])
EOF
