"""`takifx run --web` in a real headless Chromium: the 3D view shows rendered particles.

Drives Chromium over the DevTools protocol (a plain --screenshot does not wait for the
wasm viewer) and counts particle-coloured pixels. Skips only where no Chromium exists.
"""

import base64
import io
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np
import pytest
from conftest import ASSETS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None,
                                reason="no chromium on this machine (.ci/run installs Debian's)")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def screenshot(ws):
    ws.send(json.dumps({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
    while True:
        msg = json.loads(ws.recv())
        if msg.get("id") == 1:
            from PIL import Image

            png = base64.b64decode(msg["result"]["data"])
            return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def blue_pixels(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((b > 150) & (b > r + 60) & (g > 40)).sum())  # the spheres: [0.2, 0.4, 1.0]


def test_web_viewer_renders_particles_in_chromium():
    import websocket

    run = subprocess.Popen([sys.executable, "-m", "takifx.runtime.cli", "run",
                            str(ASSETS / "pbd_10k.json"), "--frames", "20", "--web"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        url = None
        for line in run.stdout:
            if line.startswith("web viewer: "):
                url = line.split(": ", 1)[1].strip()
            if "serving the web viewer" in line:
                break
        assert url and url.startswith("http://127.0.0.1:"), url
        port = free_port()
        profile = tempfile.mkdtemp()
        browser = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={profile}", f"--remote-debugging-port={port}",
             "--window-size=1280,800", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        pages = None
        for _ in range(100):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=1) as r:
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                if pages:
                    break
            except OSError:
                time.sleep(0.2)
        assert pages, "chromium's DevTools endpoint did not come up"
        ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=30)
        found, end = 0, time.time() + 90
        while time.time() < end:
            time.sleep(5)
            img = screenshot(ws)
            found = blue_pixels(img[:, : img.shape[1] * 3 // 5])  # the 3D view is on the left
            if found > 300:
                break
        ws.close()
        assert found > 300, f"only {found} particle-coloured pixels in the 3D view"
    finally:
        if browser is not None:
            browser.kill()
        run.kill()
        run.wait(timeout=10)
    # the viewer server does not outlive takifx, even killed
    web_port = int(url.split(":")[2].split("/")[0])
    end = time.time() + 10
    while time.time() < end and port_open(web_port):
        time.sleep(0.2)
    assert not port_open(web_port)


def port_open(port):
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False

