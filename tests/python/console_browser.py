"""Drives the operator console in Debian's headless Chromium for tests/it/console_browser.rs.

    console_browser.py --url http://127.0.0.1:PORT --frames tests/fixtures/pose --work DIR

Builds a .y4m from the committed fixture frames (the astronaut, then mirrored, one second
each, letterboxed to 640x480 at 30 fps) and feeds it to Chromium as the fake camera. Then
reads one command per line on stdin and answers each with one JSON line on stdout:

    goto QUERY            open /console?QUERY
    wait JS_CONDITION     wait (30 s) until the condition on `d` (body.dataset) holds
    click ID              click the element with that id
    key KEY               press a key on the page (e.g. Space)
    shot PATH             a screenshot of the page
    stats SECONDS         capture-to-command latencies (ms) over the next SECONDS
    logs                  the page's last console messages
    quit

Every answer carries `ok` and the page's dataset; a failed wait answers ok=false with the
page's state (the Rust side fails the test with it).
"""

import argparse
import json
import pathlib
import statistics
import sys
import tempfile

from PIL import Image
from playwright.sync_api import sync_playwright

W, H, FPS = 640, 480, 30


def letterbox(path: pathlib.Path) -> Image.Image:
    img = Image.open(path).convert("RGB")
    s = min(W / img.width, H / img.height)
    img = img.resize((round(img.width * s), round(img.height * s)), Image.BICUBIC)
    out = Image.new("RGB", (W, H), (40, 40, 40))
    out.paste(img, ((W - img.width) // 2, (H - img.height) // 2))
    return out


def write_y4m(frames: list, seconds_each: float, out: pathlib.Path) -> None:
    """4:2:0 planar YUV (what Chromium's fake capture reads), each image held `seconds_each`."""
    with out.open("wb") as f:
        f.write(f"YUV4MPEG2 W{W} H{H} F{FPS}:1 Ip A1:1 C420jpeg\n".encode())
        for img in frames:
            y, u, v = img.convert("YCbCr").split()
            raw = y.tobytes() + u.resize((W // 2, H // 2)).tobytes() + v.resize((W // 2, H // 2)).tobytes()
            for _ in range(round(seconds_each * FPS)):
                f.write(b"FRAME\n" + raw)


def answer(**kw) -> None:
    print(json.dumps(kw), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--frames", required=True, type=pathlib.Path)
    ap.add_argument("--work", type=pathlib.Path, default=None)
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    # Developing the page: serve console/*.js|css|html from this directory instead of the
    # binary's embedded copies (no rebuild per edit). The tests never pass it.
    ap.add_argument("--assets-from", type=pathlib.Path, default=None)
    args = ap.parse_args()
    work = args.work or pathlib.Path(tempfile.mkdtemp(prefix="console-"))
    video = work / "camera.y4m"
    write_y4m([letterbox(args.frames / "astronaut.png"), letterbox(args.frames / "astronaut_mirrored.png")], 1.0, video)
    flags = [
        "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--use-fake-ui-for-media-stream", "--use-fake-device-for-media-stream",
        f"--use-file-for-fake-video-capture={video}",
        # WebGL on the CPU (SwiftShader) for the 3D view: there is no GPU.
        "--enable-unsafe-swiftshader",
    ]
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(work / "profile"), executable_path=args.chromium, headless=True, args=flags,
            viewport={"width": 1400, "height": 900},
        )
        page = context.pages[0] if context.pages else context.new_page()
        if args.assets_from:
            def local(route):
                name = route.request.url.split("/console", 1)[1].split("?", 1)[0].lstrip("/") or "index.html"
                path = args.assets_from / name
                if name.startswith("vendor/") or not path.is_file():
                    return route.continue_()
                kind = {"js": "text/javascript", "css": "text/css", "html": "text/html"}.get(path.suffix[1:], "text/plain")
                route.fulfill(status=200, body=path.read_bytes(), content_type=kind)
            page.route("**/console**", local)
        logs = []
        page.on("console", lambda m: logs.append(f"{m.type}: {m.text}"))
        page.on("pageerror", lambda e: logs.append(f"pageerror: {e}"))
        dataset = lambda: page.evaluate("() => ({...document.body.dataset, banner: document.getElementById('banner').textContent})")
        answer(ok=True, ready=True)
        for line in sys.stdin:
            cmd, _, arg = line.strip().partition(" ")
            try:
                if cmd == "goto":
                    page.goto(f"{args.url}/console?{arg}")
                elif cmd == "wait":
                    page.wait_for_function(f"() => {{ const d = document.body.dataset; return {arg}; }}", timeout=30000)
                elif cmd == "click":
                    page.click(f"#{arg}")
                elif cmd == "key":
                    page.keyboard.press(arg)
                elif cmd == "shot":
                    page.screenshot(path=arg)
                elif cmd == "stats":
                    sent = page.evaluate("() => { const s = window.posebridgeConsole; s.latencies.length = 0; s.serverMs.length = 0; return s.framesSent; }")
                    page.wait_for_timeout(float(arg) * 1000)
                    ms, server, sent = page.evaluate("() => { const s = window.posebridgeConsole; return [s.latencies.slice(), s.serverMs.slice(), s.framesSent - %d]; }" % sent)
                    ms.sort()
                    q = lambda f: ms[min(len(ms) - 1, int(f * len(ms)))] if ms else None
                    answer(ok=bool(ms), n=len(ms), per_s=len(ms) / float(arg), sent_per_s=sent / float(arg),
                           median=statistics.median(ms) if ms else None, p95=q(0.95), p99=q(0.99),
                           server_median=statistics.median(server) if server else None, d=dataset())
                    continue
                elif cmd == "logs":
                    answer(ok=True, logs=logs[-50:], d=dataset())
                    continue
                elif cmd == "quit":
                    break
                else:
                    answer(ok=False, error=f"unknown command {cmd}")
                    continue
                answer(ok=True, d=dataset())
            except Exception as e:  # the Rust side reports it with the page's state
                d = None
                try:
                    d = dataset()
                except Exception:
                    pass
                answer(ok=False, error=f"{cmd} {arg}: {e}", d=d, logs=logs[-30:])
        context.close()


if __name__ == "__main__":
    main()
