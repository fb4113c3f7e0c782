"""A small solved result shared by the visualization tests (animate, view, compare, figures).

The short walk of ``tests/data/walk-short.toml`` (one 0.10 m right step, 21 knots, 0.6 s)
is solved once per test session into a temporary directory, without the report's outputs
(``solution.npz`` and ``summary.json`` are what the visualizations read).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

from rh5opt.cli import main

SHORT = Path(__file__).parent / "data" / "walk-short.toml"
_SOLVED: dict[str, Path] = {}


def short_result() -> Path:
    """The result directory of the short walk (solved on first use)."""
    if "short" not in _SOLVED:
        root = Path(tempfile.mkdtemp(prefix="rh5opt-viz-"))
        atexit.register(shutil.rmtree, root, True)
        out = root / "walk-short"
        code = main(["solve", str(SHORT), "--out", str(out), "--quiet", "--no-outputs"])
        assert code == 0, "the short walk did not converge"
        _SOLVED["short"] = out
    return _SOLVED["short"]


# ---------------------------------------------------------------------- viser's wire format
def viser_messages(port: int, timeout: float = 120.0) -> tuple[list[dict], int]:
    """Connect to a viser server as a browser would; return the scene and GUI messages of
    its replay of the scene (decoded) and the bytes of binary buffers (mesh arrays) they
    carried.

    Reads until viser's end-of-replay marker (``ReplayDoneMessage``, sent right after the
    state held when the client connected): a handshake, so a slow server is waited for
    and no message of the replay is missed; ``timeout`` s without it is an error (a guard
    against a hang, not a margin). Viser's frames are [8 B msgpack size][8 B compressed
    size][zstd msgpack {"messages": [...]}][binary buffers].
    """
    import time

    import msgspec
    import viser
    import websockets.sync.client
    import zstandard

    messages: list[dict] = []
    binary = 0
    end = time.monotonic() + timeout
    with websockets.sync.client.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
    ) as socket:
        while True:
            try:
                raw = socket.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                raise TimeoutError(f"no end of viser's replay after {timeout} s ({len(messages)} "
                                   "messages received)") from None
            size = int.from_bytes(raw[:8], "little")
            compressed = int.from_bytes(raw[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
            payload = msgspec.msgpack.decode(inner)
            binary += sum(payload.get("binaryBufferLengths", ()))
            for message in payload["messages"]:
                if message.get("type") == "ReplayDoneMessage":
                    return messages, binary
                messages.append(message)


# ---------------------------------------------------------------------- headless Chromium
CHROMIUM_FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--hide-scrollbars",
)


class Chromium:
    """Debian's headless Chromium driven over the DevTools protocol: open a page, wait until
    what it draws stops changing, take screenshots.

    ``--screenshot`` alone shoots when a virtual-time budget is spent, which for a viser page
    can fall before the last poses are applied (seen here: half the meshes still at the
    origin); waiting until two screenshots 2 s apart agree removes that race.
    """

    def __init__(self, executable: str, width: int = 1024, height: int = 720) -> None:
        import json
        import subprocess
        import urllib.request

        self._profile = tempfile.mkdtemp(prefix="rh5opt-chromium-")
        self._process = subprocess.Popen(
            [executable, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile}", f"--window-size={width},{height}",
             "--remote-debugging-port=0", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        endpoint = None
        for line in self._process.stderr:  # "DevTools listening on ws://127.0.0.1:PORT/..."
            if "DevTools listening on" in line:
                endpoint = line.split("DevTools listening on", 1)[1].strip()
                break
        if endpoint is None:
            self.close()
            raise RuntimeError("chromium did not start its DevTools endpoint")
        port = endpoint.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
            pages = [t for t in json.load(reply) if t.get("type") == "page"]
        import websockets.sync.client

        self._socket = websockets.sync.client.connect(pages[0]["webSocketDebuggerUrl"], max_size=None)
        self._id = 0
        self._call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)

    def _call(self, method: str, **params):
        import json

        self._id += 1
        self._socket.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self._socket.recv(timeout=120))
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str) -> None:
        self._call("Page.enable")
        self._call("Page.navigate", url=url)

    def screenshot(self) -> bytes:
        import base64

        return base64.b64decode(self._call("Page.captureScreenshot", format="png")["data"])

    def settled_screenshot(self, timeout: float = 120.0, interval: float = 2.0, first_wait: float = 4.0) -> bytes:
        """A screenshot once two taken ``interval`` s apart are identical."""
        import time

        time.sleep(first_wait)
        end = time.monotonic() + timeout
        previous = self.screenshot()
        while time.monotonic() < end:
            time.sleep(interval)
            current = self.screenshot()
            if current == previous:
                return current
            previous = current
        raise TimeoutError(f"the page kept changing for {timeout} s")

    def close(self) -> None:
        try:
            self._socket.close()
        except Exception:
            pass
        self._process.terminate()
        try:
            self._process.wait(timeout=10)
        except Exception:
            self._process.kill()
        shutil.rmtree(self._profile, ignore_errors=True)
