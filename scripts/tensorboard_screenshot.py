#!/usr/bin/env python3
"""Screenshot a TensorBoard page with headless Chromium via the DevTools protocol.

Standard library only (tiny WebSocket client).  Waits until the scalar charts
have actually drawn their SVG lines, then saves a PNG of the viewport.
usage: tensorboard_screenshot.py URL OUT.png [WIDTH HEIGHT] (see tensorboard_screenshot.sh)
"""

import base64
import json
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request

URL, OUT = sys.argv[1], sys.argv[2]
W, H = (int(sys.argv[3]), int(sys.argv[4])) if len(sys.argv) > 4 else (1600, 1900)
PORT = 9223


class WS:
    def __init__(self, url):
        hostport, path = url[len("ws://") :].split("/", 1)
        host, port = hostport.split(":")
        self.s = socket.create_connection((host, int(port)), timeout=60)
        key = base64.b64encode(os.urandom(16)).decode()
        self.s.sendall(
            (
                f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        resp = b""
        while b"\r\n\r\n" not in resp:
            resp += self.s.recv(4096)
        if b" 101 " not in resp.split(b"\r\n", 1)[0]:
            raise RuntimeError(resp.decode(errors="replace"))
        self.buf = resp.split(b"\r\n\r\n", 1)[1]
        self.next_id = 0

    def _read(self, n):
        while len(self.buf) < n:
            chunk = self.s.recv(1 << 16)
            if not chunk:
                raise EOFError
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send(self, text):
        data = text.encode()
        hdr = bytes([0x81])
        n = len(data)
        if n < 126:
            hdr += bytes([0x80 | n])
        elif n < 65536:
            hdr += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            hdr += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.s.sendall(hdr + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def recv(self):
        msg = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)
            if b0 & 0x0F in (0x1, 0x0):
                msg += payload
                if b0 & 0x80:
                    return msg.decode()

    def call(self, method, **params):
        self.next_id += 1
        self.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            m = json.loads(self.recv())
            if m.get("id") == self.next_id:
                if "error" in m:
                    raise RuntimeError(m["error"])
                return m["result"]


def js(ws, expr):
    return ws.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"].get("value")


profile = tempfile.mkdtemp(prefix="tbshot-")
chrome = subprocess.Popen(
    [
        "chromium",
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        f"--window-size={W},{H}",
        "--remote-debugging-address=127.0.0.1",
        f"--remote-debugging-port={PORT}",
        URL,
    ],
    stdout=subprocess.DEVNULL,
    stderr=subprocess.DEVNULL,
)
try:
    for _ in range(60):
        try:
            targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{PORT}/json/list", timeout=2))
            pages = [t for t in targets if t.get("type") == "page"]
            if pages:
                break
        except OSError:
            pass
        time.sleep(0.5)
    ws = WS(pages[0]["webSocketDebuggerUrl"])
    # Make the viewport (not the window) exactly W x H.
    ws.call("Emulation.setDeviceMetricsOverride", width=W, height=H, deviceScaleFactor=1, mobile=False)
    # Count chart line paths with real data; wait until the count is stable.
    count_js = (
        "Array.from(document.querySelectorAll('svg path'))" ".filter(p => (p.getAttribute('d') || '').length > 500).length"
    )
    last, stable, deadline = -1, 0, time.time() + 90
    while time.time() < deadline:
        n = js(ws, count_js) or 0
        stable = stable + 1 if (n == last and n > 0) else 0
        last = n
        if stable >= 4:  # unchanged for ~2 s
            break
        time.sleep(0.5)
    print(f"drawn line paths: {last}", file=sys.stderr)
    png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
    with open(OUT, "wb") as f:
        f.write(png)
    print(f"wrote {OUT} ({len(png) // 1024} KB)", file=sys.stderr)
finally:
    chrome.terminate()
    try:
        chrome.wait(10)
    except subprocess.TimeoutExpired:
        chrome.kill()
    subprocess.run(["rm", "-rf", profile])
