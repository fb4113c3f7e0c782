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
#: viser's end-of-replay marker: sent to a client right after the state held when it connected.
REPLAY_DONE = "ReplayDoneMessage"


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

    import viser
    import websockets.sync.client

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
            decoded, buffers = decode_viser_frame(raw)
            binary += buffers
            for message in decoded:
                if message.get("type") == REPLAY_DONE:
                    return messages, binary
                messages.append(message)


def decode_viser_frame(raw: bytes) -> tuple[list[dict], int]:
    """The messages of one of viser's websocket frames and the bytes of its binary buffers."""
    import msgspec
    import zstandard

    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    payload = msgspec.msgpack.decode(inner)
    return payload["messages"], sum(payload.get("binaryBufferLengths", ()))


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
    """Debian's headless Chromium driven over the DevTools protocol: open a page, follow the
    viser messages it receives, take screenshots once it has drawn them.

    ``--screenshot`` alone shoots when a virtual-time budget is spent, which for a viser page
    can fall before the last poses are applied (seen here: half the meshes still at the
    origin). Handshakes instead of time: the page's websocket frames are read through the
    DevTools Network events (:attr:`viser_messages`, :meth:`wait_for_messages`: e.g. viser's
    end of replay), and a screenshot is taken after the page has drawn two more animation
    frames, repeated until two in a row agree (:meth:`settled_screenshot`).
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
        #: The viser messages the page has received so far, in order.
        self.viser_messages: list[dict] = []
        self._call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)

    def _send(self, method: str, session: str | None = None, **params) -> int:
        import json

        self._id += 1
        command = {"id": self._id, "method": method, "params": params}
        if session is not None:
            command["sessionId"] = session
        self._socket.send(json.dumps(command))
        return self._id

    def _call(self, method: str, **params):
        import json

        sent = self._send(method, **params)
        while True:
            reply = json.loads(self._socket.recv(timeout=120))
            if reply.get("id") == sent and "sessionId" not in reply:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self._event(reply)

    def _event(self, event: dict) -> None:
        import base64

        method = event.get("method")
        if method == "Target.attachedToTarget":  # viser's websocket lives in a web worker:
            session = event["params"]["sessionId"]  # follow its network, then let it start
            self._send("Network.enable", session)
            self._send("Runtime.runIfWaitingForDebugger", session)
        elif method == "Network.webSocketFrameReceived":
            response = event["params"]["response"]
            if response.get("opcode") == 2:  # binary: one of viser's frames
                self.viser_messages += decode_viser_frame(base64.b64decode(response["payloadData"]))[0]

    def wait_for_messages(self, done, timeout: float = 120.0) -> None:
        """Follow the page's events until ``done(self.viser_messages)``; ``timeout`` s without
        it is an error (a hang guard)."""
        import json
        import time

        end = time.monotonic() + timeout
        while not done(self.viser_messages):
            try:
                raw = self._socket.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                raise TimeoutError(f"the page's viser messages did not arrive in {timeout} s "
                                   f"({len(self.viser_messages)} received)") from None
            self._event(json.loads(raw))

    def open(self, url: str) -> None:
        self._call("Page.enable")
        # workers (viser's websocket client is one) wait at their start until followed
        self._call("Target.setAutoAttach", autoAttach=True, waitForDebuggerOnStart=True, flatten=True)
        self._call("Network.enable")
        self._call("Page.navigate", url=url)

    def screenshot(self) -> bytes:
        import base64

        return base64.b64decode(self._call("Page.captureScreenshot", format="png")["data"])

    def drawn_screenshot(self) -> bytes:
        """A screenshot after the page has drawn two more animation frames."""
        self._call("Runtime.evaluate", awaitPromise=True, expression=(
            "new Promise(done => requestAnimationFrame(() => requestAnimationFrame(() => done(true))))"))
        return self.screenshot()

    def settled_screenshot(self, tries: int = 100) -> bytes:
        """A screenshot once two in a row (:meth:`drawn_screenshot`) are identical."""
        previous = self.drawn_screenshot()
        for _ in range(tries):
            current = self.drawn_screenshot()
            if current == previous:
                return current
            previous = current
        raise RuntimeError(f"the page kept changing over {tries} pairs of animation frames")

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
