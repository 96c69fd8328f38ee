#!/usr/bin/env python3
"""Soak: mixed traffic against the real server for N minutes, RSS sampled from outside.

Starts `BINARY serve` on loopback ports and runs, at once:
  * --clients legitimate clients posting a real photo to /v1/frames in a closed loop,
  * one client posting /v1/keypoints JSON in a closed loop,
  * a decompression bomb (4000x4000 16-bit RGBA PNG, 125 KB) every --bomb-every seconds,
  * --slow-uploaders connections that declare a 64 KB body and send one byte every 5 s
    (reconnecting when the server closes them).
Every second it samples VmRSS of the server process (/proc/PID/status). Prints one JSON
line per --window seconds (RSS, legitimate requests, success ratio, p50/p99) and a summary,
and writes the RSS curve as an SVG (--svg).

    python3 loadtest/soak.py target/release/posebridge --minutes 10 --svg docs/soak_rss.svg
"""
import argparse
import http.client
import json
import os
import socket
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bomb import bomb_png, free_port, rss_kb  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KEYPOINTS = json.dumps({"keypoints": [
    {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0, "visibility": 0.99},
    {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0, "visibility": 0.99},
    {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0, "visibility": 0.99},
    {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0, "visibility": 0.99},
    {"name": "left_elbow", "x": 0.22, "y": -0.25, "z": -0.05, "visibility": 0.2},
    {"name": "left_wrist", "x": 0.3, "y": -0.02, "z": -0.15, "visibility": 0.97}]}).encode()


class Log:
    def __init__(self):
        self.lock = threading.Lock()
        self.events = []  # (t, kind, status, seconds)

    def add(self, kind, status, seconds):
        with self.lock:
            self.events.append((time.monotonic(), kind, status, seconds))


def post_loop(port, path, ctype, body, kind, log, stop, pause=0.0):
    conn = None
    while not stop.is_set():
        t = time.monotonic()
        try:
            if conn is None:
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            conn.request("POST", path, body=body, headers={"content-type": ctype})
            r = conn.getresponse()
            r.read()
            log.add(kind, r.status, time.monotonic() - t)
            if r.getheader("connection", "").lower() == "close":
                conn.close()
                conn = None
        except Exception:
            log.add(kind, 0, time.monotonic() - t)
            conn = None
        if pause:
            stop.wait(pause)


def slow_uploader(port, stop, log):
    while not stop.is_set():
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=10)
            s.sendall(b"POST /v1/frames HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                      b"Content-Length: 65536\r\n\r\n")
            opened = time.monotonic()
            while not stop.is_set():
                s.sendall(b"\xff")
                if stop.wait(5):
                    break
            s.close()
            log.add("slow", 1, time.monotonic() - opened)
        except OSError:
            log.add("slow", 0, 0.0)
            stop.wait(1)


def percentile(values, p):
    if not values:
        return None
    v = sorted(values)
    return v[min(len(v) - 1, int(p / 100 * len(v)))]


def svg(series, path, title):
    w, h, pad = 720, 300, 50
    t_max = max(t for t, _ in series) or 1
    r_max = max(max(r for _, r in series) * 1.1, 1)
    pts = " ".join(f"{pad + t / t_max * (w - 2 * pad):.1f},{h - pad - r / r_max * (h - 2 * pad):.1f}"
                   for t, r in series)
    ticks = "".join(
        f'<text x="{pad - 6}" y="{h - pad - f * (h - 2 * pad) + 4:.0f}" font-size="11" text-anchor="end">'
        f"{r_max * f:.0f}</text>" for f in (0, 0.25, 0.5, 0.75, 1))
    xt = "".join(
        f'<text x="{pad + f * (w - 2 * pad):.0f}" y="{h - pad + 16}" font-size="11" text-anchor="middle">'
        f"{t_max * f / 60:.1f}</text>" for f in (0, 0.25, 0.5, 0.75, 1))
    with open(path, "w") as f:
        f.write(f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif">'
                f'<rect width="{w}" height="{h}" fill="white"/>'
                f'<text x="{w / 2}" y="20" text-anchor="middle" font-size="13">{title}</text>'
                f'<line x1="{pad}" y1="{h - pad}" x2="{w - pad}" y2="{h - pad}" stroke="black"/>'
                f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{h - pad}" stroke="black"/>'
                f"{ticks}{xt}"
                f'<text x="{w / 2}" y="{h - 12}" text-anchor="middle" font-size="11">minutes</text>'
                f'<text x="14" y="{h / 2}" font-size="11" transform="rotate(-90 14 {h / 2})" '
                f'text-anchor="middle">VmRSS MB</text>'
                f'<polyline points="{pts}" fill="none" stroke="#1f77b4" stroke-width="1.5"/></svg>\n')


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--minutes", type=float, default=2.0)
    ap.add_argument("--clients", type=int, default=2)
    ap.add_argument("--slow-uploaders", type=int, default=4)
    ap.add_argument("--bomb-every", type=float, default=5.0)
    ap.add_argument("--window", type=float, default=30.0)
    ap.add_argument("--svg", default="")
    ap.add_argument("--label", default="")
    args = ap.parse_args()
    photo = open(os.path.join(ROOT, "tests/fixtures/pose/astronaut.jpg"), "rb").read()
    bomb = bomb_png()
    port = free_port()
    proc = subprocess.Popen(
        [args.binary, "serve", "--http-addr", f"127.0.0.1:{port}",
         "--grpc-addr", f"127.0.0.1:{free_port()}", "--teleop-addr", f"127.0.0.1:{free_port()}"],
        env=dict(os.environ, RUST_LOG="warn"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stop = threading.Event()
    log = Log()
    try:
        for _ in range(600):
            try:
                c = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
                c.request("GET", "/readyz")
                if c.getresponse().status == 200:
                    break
            except OSError:
                pass
            time.sleep(0.1)
        else:
            sys.exit("server did not become ready")
        threads = [threading.Thread(target=post_loop, args=(port, "/v1/frames", "image/jpeg", photo, "frame", log, stop))
                   for _ in range(args.clients)]
        threads.append(threading.Thread(target=post_loop, args=(port, "/v1/keypoints", "application/json", KEYPOINTS, "keypoints", log, stop, 0.05)))
        threads.append(threading.Thread(target=post_loop, args=(port, "/v1/frames", "image/png", bomb, "bomb", log, stop, args.bomb_every)))
        threads += [threading.Thread(target=slow_uploader, args=(port, stop, log)) for _ in range(args.slow_uploaders)]
        for t in threads:
            t.daemon = True
            t.start()
        start = time.monotonic()
        series, next_report, last = [], start + args.window, 0
        while time.monotonic() - start < args.minutes * 60:
            time.sleep(1)
            now = time.monotonic()
            series.append((now - start, rss_kb(proc.pid) / 1024))
            if now >= next_report:
                with log.lock:
                    window = [e for e in log.events[last:] if e[1] == "frame"]
                    last = len(log.events)
                ok = [e[3] for e in window if e[2] == 200]
                print(json.dumps({"label": args.label, "t_s": round(now - start), "rss_mb": round(series[-1][1]),
                                  "frames": len(window), "frame_success": round(len(ok) / max(len(window), 1), 4),
                                  "p50_ms": round(1e3 * (percentile(ok, 50) or 0), 1),
                                  "p99_ms": round(1e3 * (percentile(ok, 99) or 0), 1)}), flush=True)
                next_report += args.window
        stop.set()
        with log.lock:
            events = list(log.events)
        summary = {"label": args.label, "minutes": args.minutes, "clients": args.clients,
                   "slow_uploaders": args.slow_uploaders, "bomb_every_s": args.bomb_every,
                   "rss_start_mb": round(series[0][1]), "rss_end_mb": round(series[-1][1]),
                   "rss_max_mb": round(max(r for _, r in series))}
        tail = [r for t, r in series if t >= series[-1][0] / 2]
        summary["rss_second_half_min_max_mb"] = [round(min(tail)), round(max(tail))]
        for kind in ("frame", "keypoints", "bomb"):
            ev = [e for e in events if e[1] == kind]
            ok = [e[3] for e in ev if e[2] == 200]
            statuses = {}
            for e in ev:
                statuses[str(e[2])] = statuses.get(str(e[2]), 0) + 1
            summary[kind] = {"requests": len(ev), "success": round(len(ok) / max(len(ev), 1), 4),
                             "p99_ms": round(1e3 * (percentile(ok, 99) or 0), 1), "statuses": statuses}
        print(json.dumps(summary), flush=True)
        if args.svg:
            svg(series, args.svg, f"posebridge soak: VmRSS over {args.minutes:g} min "
                f"({args.clients} clients, {args.slow_uploaders} slow uploaders, a bomb every {args.bomb_every:g} s)")
    finally:
        stop.set()
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()
