#!/usr/bin/env python3
"""`make bench-compare` (issue 18): MediaPipe's Python package and posebridge on the same
frames in one sitting, interleaved, so that load from the shared machine falls on all
sides alike; the table and a plot go into docs/performance.md.

Sides, each measured once per round, the order rotating between rounds:
  MediaPipe     static and tracking mode, 1 and 2 processes, on tests/fixtures/pose; and
                tracking mode over the teleop client's own frame sequence (1 process);
  REST          posebridge-loadtest, closed loop at concurrency 4 (saturation), against a
                server per backend × tier, on tests/fixtures/pose;
  in process    `posebridge bench`: the bare sessions' limit with 2 threads, per backend × tier;
  teleop        examples/teleop_client, 1/2/4 streams at 30 fps (ROI tracking) against
                servers with and without the teleop lane (`--teleop-threads 0` is the
                path before the lane), per backend at `exact`.
Every server is started once, before the first round, and kept up throughout.
Each figure reported is the median over rounds; the raw rows are in target/compare/.

Usage: tools/.venv-reference/bin/python tools/bench_compare.py [--rounds 3] [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target/release/posebridge"
LOADTEST = ROOT / "target/release/posebridge-loadtest"
CLIENT = ROOT / "target/release/examples/teleop_client"
OUT = ROOT / "target/compare"
FIXTURES = ROOT / "tests/fixtures/pose"
STREAM_FRAMES = OUT / "stream_frames"
DOC = ROOT / "docs/performance.md"
PLOT = ROOT / "docs/bench-compare.svg"
BEGIN, END = "<!-- bench-compare: begin -->", "<!-- bench-compare: end -->"

TIERS = {
    "onnxruntime exact": ["--backend", "onnxruntime", "--precision", "exact"],
    "openvino exact": ["--backend", "openvino", "--precision", "exact"],
    "openvino fast": ["--backend", "openvino", "--precision", "fast"],
    "openvino fastest": ["--backend", "openvino", "--precision", "fastest"],
}
# Teleop servers: the lane on (the default) and off (the path before it).
TELEOP = {
    "onnxruntime exact, no lane (before)": TIERS["onnxruntime exact"] + ["--teleop-threads", "0"],
    "onnxruntime exact, lane": TIERS["onnxruntime exact"],
    "openvino exact, no lane": TIERS["openvino exact"] + ["--teleop-threads", "0"],
    "openvino exact, lane": TIERS["openvino exact"],
    "openvino fastest, lane": TIERS["openvino fastest"],
}
# OpenVINO's model cache, emptied before the servers start: the first server of each tier
# compiles (cold), and one more start of `openvino exact` at the end imports (warm).
OV_CACHE = OUT / "openvino-cache"
MEDIAPIPE = [("static", 1), ("tracking", 1), ("static", 2), ("tracking", 2), ("sequence", 1)]
STREAMS = [1, 2, 4]
CORES = os.cpu_count() or 1


def log(*a) -> None:
    print(*a, file=sys.stderr, flush=True)


class Server:
    """One `posebridge serve` on its own three loopback ports."""

    def __init__(self, name: str, flags: list[str], base: int):
        self.name, self.http, self.grpc, self.teleop = name, base, base + 1, base + 2
        logf = open(OUT / f"server-{base}.log", "w")
        self.proc = subprocess.Popen(
            [str(BIN), "serve", "--http-addr", f"127.0.0.1:{self.http}", "--grpc-addr", f"127.0.0.1:{self.grpc}",
             "--teleop-addr", f"127.0.0.1:{self.teleop}", *flags],
            stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT,
            env={**os.environ, "POSEBRIDGE_OPENVINO_CACHE_DIR": str(OV_CACHE)})

    def wait_ready(self, timeout: float = 300.0) -> None:
        start = time.time()
        while time.time() - start < timeout:
            if self.proc.poll() is not None:
                raise SystemExit(f"server {self.name} exited; see {OUT}/server-{self.http}.log")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.http}/readyz", timeout=2) as r:
                    if r.status == 200:
                        self.ready_s = time.time() - start
                        return
            except OSError:
                pass
            time.sleep(0.3)
        raise SystemExit(f"server {self.name} not ready in {timeout} s")

    def cpu_s(self) -> float:
        """CPU seconds the server has used (every thread), from /proc."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def cpu_class() -> str:
    """The CPU the run is on and the vector extensions the tiers depend on: the bf16 tiers
    run bf16 only where OpenVINO finds AMX or AVX-512 bf16, and fp32 elsewhere."""
    info = Path("/proc/cpuinfo").read_text()
    model = re.search(r"^model name\s*: (.*)$", info, re.M)
    flags = set(re.search(r"^flags\s*: (.*)$", info, re.M).group(1).split())
    have = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags]
    return f"{CORES} × {model.group(1) if model else 'unknown CPU'}, {' '.join(have) or 'no AVX2'}"


def run(cmd: list, timeout: float) -> str:
    return subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True, cwd=ROOT,
                          timeout=timeout).stdout


def mediapipe(mode: str, procs: int, seconds: float) -> dict:
    folder = STREAM_FRAMES if mode == "sequence" else FIXTURES
    out = run([sys.executable, ROOT / "tools/bench_mediapipe.py", folder, "--mode", mode, "--processes", procs,
               "--seconds", seconds, "--json"], timeout=seconds * 10 + 120)
    return json.loads(out.strip().splitlines()[-1])


def rest(server: Server, seconds: float) -> dict:
    path = OUT / "rest.json"
    cpu = server.cpu_s()
    run([LOADTEST, "--url", f"http://127.0.0.1:{server.http}", "--frames", FIXTURES, "--duration", seconds,
         "--warmup", 1, "--out", path, "closed", "--concurrency", 4], timeout=seconds * 4 + 60)
    used = server.cpu_s() - cpu
    r = json.loads(path.read_text())["runs"][0]
    # The warm-up second's frames used CPU too: count them at the measured rate.
    frames = r["throughput"] * (seconds + 1)
    return {"fps": r["throughput"], "p50": r["ok_latency_ms"]["p50"], "p99": r["ok_latency_ms"]["p99"],
            "cpu_ms_per_frame": 1e3 * used / max(frames, 1)}


def in_process(flags: list[str], seconds: float) -> dict:
    out = run([BIN, "bench", "--frames", FIXTURES, "--rounds", 1, "--concurrency", 2, "--seconds", seconds,
               "--openvino-cache-dir", OV_CACHE, *flags], timeout=seconds * 10 + 120)
    bare = float(re.search(r"\| bare sessions \(2 threads\) \| ([\d.]+) \|", out).group(1))
    pipeline = float(re.search(r"\| in-process pipeline \(2 callers\) \| ([\d.]+) \|", out).group(1))
    return {"bare_fps": bare, "pipeline_fps": pipeline}


def landmark_inference(server: Server) -> tuple[float, int]:
    """Seconds spent in, and calls of, the pose landmark model so far, the REST pool's and
    the teleop lane's sessions together (the server's /metrics)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{server.http}/metrics", timeout=5) as r:
        text = r.read().decode()

    def total(kind: str) -> float:
        pattern = rf'^posebridge_inference_duration_seconds_{kind}{{model="pose_landmark_full(?:/teleop)?"}} (\S+)$'
        return sum(float(v) for v in re.findall(pattern, text, re.M))
    return total("sum"), int(total("count"))


def teleop(server: Server, streams: int, seconds: float) -> dict:
    cpu, (lm_s, lm_n) = server.cpu_s(), landmark_inference(server)
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = run([CLIENT, "--addr", f"http://127.0.0.1:{server.teleop}", "--inference",
               f"http://127.0.0.1:{server.grpc}", "--streams", streams, "--fps", 30, "--seconds", seconds,
               "--quiet", "--json"], timeout=seconds * 4 + 60)
    used = server.cpu_s() - cpu
    lm_s2, lm_n2 = landmark_inference(server)
    child2 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rows = json.loads(out.strip().splitlines()[-1])
    sent = sum(r["sent"] for r in rows)
    commands = sum(r["commands"] for r in rows)
    return {
        "p50": statistics.mean(r["p50_ms"] for r in rows),
        "p99": max(r["p99_ms"] for r in rows),
        "server_p50": statistics.mean(r["server_p50_ms"] for r in rows),
        "server_p99": max(r["server_p99_ms"] for r in rows),
        "sent": sent,
        "dropped_pct": 100.0 * sum(r["dropped"] for r in rows) / max(sent, 1),
        # Where two cores go: the server's CPU per frame it answered, the landmark model's
        # share of it (wall time inside the model's calls, one thread each), and the client's.
        "frames_per_s": commands / seconds,
        "server_cpu_ms": 1e3 * used / max(commands, 1),
        "landmark_ms": 1e3 * (lm_s2 - lm_s) / max(lm_n2 - lm_n, 1),
        "client_cores": (child2.ru_utime + child2.ru_stime - child.ru_utime - child.ru_stime) / seconds,
    }


def cells(servers: dict[str, Server]) -> list[tuple]:
    c = [("mediapipe", m, p) for m, p in MEDIAPIPE]
    c += [("rest", t) for t in TIERS]
    c += [("inproc", t) for t in TIERS]
    c += [("teleop", t, n) for t in TELEOP for n in STREAMS]
    return c


def measure(cell: tuple, servers: dict[str, Server], seconds: float) -> dict:
    kind = cell[0]
    if kind == "mediapipe":
        return mediapipe(cell[1], cell[2], seconds)
    if kind == "rest":
        return rest(servers[cell[1]], seconds)
    if kind == "inproc":
        return in_process(TIERS[cell[1]], seconds)
    return teleop(servers[cell[1]], cell[2], seconds)


def median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def spread(rows: list[dict], key: str) -> str:
    vals = [r[key] for r in rows]
    return f"{min(vals):.1f}–{max(vals):.1f}" if len(vals) > 1 else "–"


def report(results: dict[tuple, list[dict]], meta: dict) -> tuple[str, dict]:
    """The markdown section and the figures the plot needs."""
    mp = {(m, p): results[("mediapipe", m, p)] for m, p in MEDIAPIPE}
    mp2 = median(mp[("static", 2)], "fps")
    mp2_cpu = median(mp[("static", 2)], "cpu_ms_per_frame")
    lines = [BEGIN, "", f"Run of {meta['date']} ({meta['rounds']} rounds of {meta['seconds']:.0f} s per side, "
             f"interleaved; load average {meta['load_before']} before, {meta['load_after']} after; "
             f"{meta['minutes']:.0f} min; {meta['cpu']}). Medians over rounds, [min–max] beside them.", "",
             "```sh", "make bench-compare   # = " + meta["command"], "```", "",
             "| side | frames/s [min–max] | ms/frame | vs MediaPipe static, 2 processes | CPU ms per frame | "
             "frames per CPU-second vs MediaPipe static, 2 processes |", "|---|---|---|---|---|---|"]
    for (m, p), rows in mp.items():
        fps = median(rows, "fps")
        what = {"static": "static mode", "tracking": "tracking mode",
                "sequence": "tracking mode, the teleop stream's frames"}[m]
        lines.append(f"| MediaPipe, {what}, {p} process{'es' if p > 1 else ''} | {fps:.1f} [{spread(rows, 'fps')}] | "
                     f"{median(rows, 'ms_per_frame'):.2f} | {fps / mp2:.2f}× | "
                     f"{median(rows, 'cpu_ms_per_frame'):.1f} | {mp2_cpu / median(rows, 'cpu_ms_per_frame'):.2f}× |")
    bars = []
    for t in TIERS:
        rows = results[("rest", t)]
        fps = median(rows, "fps")
        bars.append((f"posebridge REST\n{t}", fps))
        lines.append(f"| posebridge REST, {t}, closed loop c=4 (p50 / p99 {median(rows, 'p50'):.0f} / "
                     f"{median(rows, 'p99'):.0f} ms) | {fps:.1f} [{spread(rows, 'fps')}] | – | {fps / mp2:.2f}× | "
                     f"{median(rows, 'cpu_ms_per_frame'):.1f} | {mp2_cpu / median(rows, 'cpu_ms_per_frame'):.2f}× |")
    lines += ["", "| backend / tier | in-process limit: bare sessions, 2 threads, frames/s | in-process pipeline, "
              "2 callers | REST at saturation | REST / in-process limit |", "|---|---|---|---|---|"]
    figures = {"mp": [(f"MediaPipe {m}\n{p} proc", median(r, "fps")) for (m, p), r in mp.items()], "rest": bars}
    service_ratio = {}
    for t in TIERS:
        ip = results[("inproc", t)]
        bare, fps = median(ip, "bare_fps"), median(results[("rest", t)], "fps")
        service_ratio[t] = fps / bare
        lines.append(f"| {t} | {bare:.1f} | {median(ip, 'pipeline_fps'):.1f} | {fps:.1f} | {fps / bare:.2f} |")
    seq_ms = median(mp[("sequence", 1)], "ms_per_frame")
    lines += ["", f"Teleop streams at 30 fps each, ROI tracking, end to end at the client (MediaPipe's tracking "
              f"mode on the same stream frames: {seq_ms:.2f} ms/frame):", "",
              "| server | streams | p50 ms (mean of streams) | p99 ms (worst stream) | server p50 / p99 ms | "
              "dropped | p50 / MediaPipe tracking | frames answered/s | server CPU ms per frame | "
              "landmark model ms per call | client cores |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    figures["teleop"] = {}
    for t in TELEOP:
        for n in STREAMS:
            rows = results[("teleop", t, n)]
            p50, p99 = median(rows, "p50"), median(rows, "p99")
            figures["teleop"].setdefault(t, []).append((n, p50, p99))
            lines.append(f"| {t} | {n} | {p50:.1f} [{spread(rows, 'p50')}] | {p99:.1f} [{spread(rows, 'p99')}] | "
                         f"{median(rows, 'server_p50'):.1f} / {median(rows, 'server_p99'):.1f} | "
                         f"{median(rows, 'dropped_pct'):.1f} % | {p50 / seq_ms:.2f} | "
                         f"{median(rows, 'frames_per_s'):.1f} | {median(rows, 'server_cpu_ms'):.1f} | "
                         f"{median(rows, 'landmark_ms'):.1f} | {median(rows, 'client_cores'):.2f} |")
    # The targets of issue 18, each from this run's own figures.
    before = results[("teleop", "onnxruntime exact, no lane (before)", 1)]
    mp_track2 = median(mp[("tracking", 2)], "fps")
    lines += ["", "Against the issue's targets, this run:", ""]
    for t in TIERS:
        lines.append(f"- REST at saturation, {t}: {median(results[('rest', t)], 'fps') / mp2:.2f}× MediaPipe "
                     f"in two processes (target ≥ 1.5×); REST / in-process limit {service_ratio[t]:.2f} "
                     f"(target ≥ 0.85).")
    for t in [t for t in TELEOP if "lane" in t and "no lane" not in t]:
        one, four = results[("teleop", t, 1)], results[("teleop", t, 4)]
        lines.append(f"- One stream, {t}: p99 {median(one, 'p99'):.1f} ms = {median(one, 'p99') / median(before, 'p99'):.2f}× "
                     f"the path before (target ≤ 0.5×); p50 {median(one, 'p50'):.1f} ms against MediaPipe's "
                     f"{seq_ms:.1f} ms tracking (target ≤ 1×: {median(one, 'p50') / seq_ms:.2f}×); four streams drop "
                     f"{median(four, 'dropped_pct'):.1f} % (target ≤ 10 %): {median(four, 'frames_per_s'):.0f} of "
                     f"120 frames/s answered, {median(four, 'frames_per_s') / mp_track2:.2f}× MediaPipe's tracking "
                     f"mode in two processes ({mp_track2:.1f} frames/s); at {median(four, 'server_cpu_ms'):.1f} CPU ms "
                     f"per frame (a landmark model call {median(four, 'landmark_ms'):.1f} ms, wall) and "
                     f"{median(four, 'client_cores'):.2f} cores for the client, {CORES} cores hold at most "
                     f"{(CORES - median(four, 'client_cores')) * 1e3 / median(four, 'server_cpu_ms'):.0f} frames/s.")
    lines += ["", "Start to ready (models loaded, compiled or imported from OpenVINO's cache, warmed; one server "
              "at a time, in this order, the cache empty before the first): " + ", ".join(
        f"{t} {s:.1f} s" for t, s in meta["ready"].items()) + "."]
    lines += ["", f"Plot: [{PLOT.name}]({PLOT.name}).", "", END]
    return "\n".join(lines), figures


def plot(figures: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 5))
    names = [n for n, _ in figures["mp"] + figures["rest"]]
    vals = [v for _, v in figures["mp"] + figures["rest"]]
    colors = ["tab:gray"] * len(figures["mp"]) + ["tab:blue"] * len(figures["rest"])
    a.barh(range(len(vals)), vals, color=colors)
    a.set_yticks(range(len(vals)), names, fontsize=7)
    a.invert_yaxis()
    a.set_xlabel("frames/s (median of rounds)")
    a.set_title("Throughput, same frames, one sitting")
    for t, pts in figures["teleop"].items():
        n = [p[0] for p in pts]
        line, = b.plot(n, [p[1] for p in pts], marker="o", label=f"{t} p50")
        b.plot(n, [p[2] for p in pts], marker="x", linestyle="--", color=line.get_color(), label=f"{t} p99")
    b.set_xticks(STREAMS)
    b.set_xlabel("teleop streams at 30 fps")
    b.set_ylabel("end-to-end ms")
    b.set_title("Teleop latency")
    b.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(PLOT)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--no-doc", action="store_true", help="print the section instead of writing the doc")
    args = parser.parse_args()
    for p in (BIN, LOADTEST, CLIENT):
        if not p.exists():
            raise SystemExit(f"{p} is missing: cargo build --release --workspace --example teleop_client")
    OUT.mkdir(parents=True, exist_ok=True)
    run([CLIENT, "--save-frames", STREAM_FRAMES], timeout=120)
    shutil.rmtree(OV_CACHE, ignore_errors=True)
    started, load_before = time.time(), os.getloadavg()[0]
    servers: dict[str, Server] = {}
    try:
        for i, (name, flags) in enumerate({**TIERS, **TELEOP}.items()):
            if name in TELEOP and TELEOP[name] == TIERS.get(name.removesuffix(", lane")):
                servers[name] = servers[name.removesuffix(", lane")]  # the same server
                continue
            servers[name] = Server(name, flags, 18400 + 10 * i)
            servers[name].wait_ready()
        # Start to ready again with the cache the first `openvino exact` start filled.
        warm = Server("openvino exact, cache warm", TIERS["openvino exact"], 18490)
        warm.wait_ready()
        warm.stop()
        todo = cells(servers)
        results: dict[tuple, list[dict]] = {c: [] for c in todo}
        with open(OUT / "results.jsonl", "w") as raw:
            for r in range(args.rounds):
                # Rotate the order so that no side always runs in the same part of a round.
                k = r * len(todo) // args.rounds
                for cell in todo[k:] + todo[:k]:
                    log(f"round {r + 1}/{args.rounds}: {cell}")
                    row = measure(cell, servers, args.seconds)
                    results[cell].append(row)
                    raw.write(json.dumps({"round": r, "cell": cell, **row}) + "\n")
                    raw.flush()
    finally:
        for s in {id(s): s for s in servers.values()}.values():
            s.stop()
    meta = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(started)),
        "rounds": args.rounds, "seconds": args.seconds,
        "load_before": f"{load_before:.1f}", "load_after": f"{os.getloadavg()[0]:.1f}",
        "minutes": (time.time() - started) / 60,
        "cpu": cpu_class(),
        "ready": {**{n: s.ready_s for n, s in servers.items() if n in TIERS or "no lane" in n},
                  warm.name: warm.ready_s},
        "command": f"tools/.venv-reference/bin/python tools/bench_compare.py --rounds {args.rounds} --seconds {args.seconds:g}",
    }
    section, figures = report(results, meta)
    plot(figures)
    if args.no_doc:
        print(section)
        return
    doc = DOC.read_text()
    if BEGIN in doc and END in doc:
        doc = doc[: doc.index(BEGIN)] + section + doc[doc.index(END) + len(END):]
    else:
        doc = doc.rstrip() + "\n\n" + section + "\n"
    DOC.write_text(doc)
    print(section)


if __name__ == "__main__":
    main()
