#!/usr/bin/env python3
"""Decompression-bomb memory test, measured from outside the server process.

Starts `BINARY serve` on loopback ports, then for each concurrency sends that many
copies of a PNG that is ~125 KB on the wire and 4000x4000 16-bit RGBA decoded
(128 MB of samples; inside the default max_pixels), all at once, a few rounds. VmRSS of
the server process is sampled from /proc/PID/status every 10 ms. Prints one JSON line
per concurrency (peak RSS, statuses, slowest answer) and the RSS after idling.

    python3 loadtest/bomb.py target/release/posebridge [--rounds 3] [--idle 20]
"""
import argparse
import http.client
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib


def bomb_png(width=4000, height=4000):
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    # 16-bit RGBA (colour type 6, depth 16): 8 bytes a pixel, one filter byte a row.
    row = b"\0" + b"\x40" * (width * 8)
    raw = zlib.compress(row * height, 9)
    ihdr = struct.pack(">IIBBBBB", width, height, 16, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kb(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return 0
    return 0


class Sampler(threading.Thread):
    def __init__(self, pid):
        super().__init__(daemon=True)
        self.pid, self.peak, self.stop = pid, 0, False

    def run(self):
        while not self.stop:
            self.peak = max(self.peak, rss_kb(self.pid))
            time.sleep(0.01)


def post(port, body, out):
    t = time.monotonic()
    try:
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        c.request("POST", "/v1/frames", body=body, headers={"content-type": "image/png"})
        r = c.getresponse()
        payload = r.read()
        kind = ""
        if r.status != 200:
            try:
                kind = json.loads(payload).get("kind", "")
            except ValueError:
                pass
        out.append((r.status, kind, time.monotonic() - t))
    except Exception as e:  # a reset connection is a result too
        out.append((0, type(e).__name__, time.monotonic() - t))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("binary")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--idle", type=float, default=20.0)
    ap.add_argument("--concurrency", default="4,8,16")
    ap.add_argument("--label", default="")
    args = ap.parse_args()
    body = bomb_png()
    port = free_port()
    env = dict(os.environ, RUST_LOG="warn")
    proc = subprocess.Popen(
        [args.binary, "serve", "--http-addr", f"127.0.0.1:{port}",
         "--grpc-addr", f"127.0.0.1:{free_port()}", "--teleop-addr", f"127.0.0.1:{free_port()}"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
        base = rss_kb(proc.pid)
        print(json.dumps({"label": args.label, "png_bytes": len(body), "ready_rss_mb": base // 1024}))
        for n in [int(x) for x in args.concurrency.split(",")]:
            sampler = Sampler(proc.pid)
            sampler.start()
            results = []
            for _ in range(args.rounds):
                threads = [threading.Thread(target=post, args=(port, body, results)) for _ in range(n)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
            sampler.stop = True
            sampler.join()
            statuses = {}
            for status, kind, _ in results:
                key = f"{status} {kind}".strip()
                statuses[key] = statuses.get(key, 0) + 1
            print(json.dumps({"label": args.label, "concurrency": n, "requests": len(results),
                              "peak_rss_mb": sampler.peak // 1024, "statuses": statuses,
                              "slowest_s": round(max(r[2] for r in results), 2)}))
        time.sleep(args.idle)
        print(json.dumps({"label": args.label, "idle_s": args.idle, "rss_after_idle_mb": rss_kb(proc.pid) // 1024}))
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()
