"""Headless Chromium for tests: open a page, collect its console errors, its figures and a screenshot.

A small Chrome DevTools Protocol (CDP) client over ``--remote-debugging-pipe``, standard library plus
numpy and OpenCV (to decode the screenshot), no websocket library, selenium or puppeteer. Chromium reads
CDP messages on its fd 3 and writes them on its fd 4, each a JSON object followed by a NUL byte.

Coordinates are page CSS pixels, origin at the top-left of the document, x right, y down. Screenshots are
taken at device scale factor 1, so a CSS pixel is a screenshot pixel, and are (H, W, 3) uint8 BGR (the
channel order of OpenCV and of the project's images).

Usage::

    reason = skip_reason()  # None when a headless chromium starts and answers
    if reason:
        pytest.skip(reason)
    page = open_page(tmp_path / "report.html")
    assert page.errors == ()
    assert all(not region_is_blank(page.screenshot, f.box) for f in page.figures)

Open several pages on one browser with ``with Browser() as browser: browser.open_page(...)``; every page
gets its own browser context (no shared cache or storage) and is closed afterwards.

What a page is given: the load event, then every ``<img>`` loaded or failed (lazy ones are switched to
eager first) and decoded, then two animation frames. Messages logged later than the screenshot (a
``setTimeout`` of seconds) are not seen. Pages taller than 16384 CSS px are captured down to that height.
Chromium's stderr (D-Bus and GPU noise, the Debian launcher's own complaints) goes to a file in the
browser's temporary directory; its last useful line ends up in launch errors.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import functools
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

DEFAULT_FIGURE_SELECTOR = "figure img, img.figure"
INSTALL_HINT = "sudo apt-get install -y chromium"
_CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
_URL_SCHEMES = ("file:", "http:", "https:", "data:", "about:")
_MAX_HEIGHT = 16384  # CSS px; taller pages are captured down to this height (see PageResult.truncated)


class ChromiumError(RuntimeError):
    """Chromium could not be started, died, or answered a command with an error."""


class ChromiumTimeoutError(ChromiumError, TimeoutError):
    """Chromium did not answer, or a page did not finish loading, within the time allowed."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle in page CSS pixels (= screenshot pixels): x right, y down."""

    x: float
    y: float
    width: float
    height: float

    def pixel_slices(self, shape: tuple[int, ...], inset: int = 0) -> tuple[slice, slice]:
        """Row and column slices of the box's pixels, clipped to an image of ``shape``.

        Edges are rounded to the nearest pixel, as Chromium snaps a drawn image to the pixel grid (an image
        laid out at y = 111.875 is drawn from row 112).

        Args:
            shape: the image's shape, (H, W, ...).
            inset: pixels to drop on every side (to skip anti-aliased edges).

        Returns:
            ``(rows, cols)``; empty slices when the box lies outside the image.
        """
        h, w = int(shape[0]), int(shape[1])
        x0 = min(max(round(self.x) + inset, 0), w)
        y0 = min(max(round(self.y) + inset, 0), h)
        x1 = min(max(round(self.x + self.width) - inset, x0), w)
        y1 = min(max(round(self.y + self.height) - inset, y0), h)
        return slice(y0, y1), slice(x0, x1)


@dataclass(frozen=True)
class ConsoleMessage:
    """One error or warning the page produced.

    Attributes:
        source: ``"console"`` (console.error / console.warn / console.assert), ``"exception"`` (an uncaught
            exception or rejected promise), or the Log domain's source for browser-side messages
            (``"network"`` for a failed resource load, ``"javascript"``, ``"violation"``, ``"security"``...).
        level: ``"error"`` or ``"warning"``.
        text: the message (for a failed load, e.g. ``"Failed to load resource: net::ERR_FILE_NOT_FOUND"``).
        url: the script or resource it concerns; ``""`` when none.
        line: 1-based line in ``url``; ``None`` when unknown.
    """

    source: str
    level: str
    text: str
    url: str = ""
    line: int | None = None

    def __str__(self) -> str:
        where = f" ({self.url}{'' if self.line is None else f':{self.line}'})" if self.url else ""
        return f"{self.level} [{self.source}] {self.text}{where}"


@dataclass(frozen=True)
class Figure:
    """One element that matched the figure selector.

    Attributes:
        index: position in document order among the matches.
        tag: lower-case tag name (``"img"``).
        id: the element's id; ``""`` when none.
        alt: its ``alt`` attribute; ``""`` when none.
        src: the URL it shows (``currentSrc``; a long ``data:`` URI is cut to its first 40 characters and
            its length); ``""`` for a non-image element.
        natural_width: intrinsic width in image pixels; 0 when the image failed to load (or is no image).
        natural_height: intrinsic height in image pixels; 0 likewise.
        complete: the browser finished with it (loaded or failed).
        box: where it is drawn, page CSS pixels (= screenshot pixels).
    """

    index: int
    tag: str
    id: str
    alt: str
    src: str
    natural_width: int
    natural_height: int
    complete: bool
    box: Box

    @property
    def loaded(self) -> bool:
        """Whether the image decoded to a nonzero size."""
        return self.complete and self.natural_width > 0 and self.natural_height > 0


@dataclass(frozen=True, eq=False)
class PageResult:
    """What :func:`open_page` saw.

    Attributes:
        url: the URL navigated to.
        title: ``document.title``.
        messages: errors and warnings in the order they arrived (console, uncaught exceptions, Log entries).
        figures: the elements matching the figure selector, in document order.
        screenshot: (H, W, 3) uint8 BGR, the full page at device scale factor 1; W is the viewport width,
            H the document height (at most 16384).
        content_height: the document's height in CSS px (H unless ``truncated``).
        truncated: the document was taller than 16384 px and the screenshot shows its top part only.
    """

    url: str
    title: str
    messages: tuple[ConsoleMessage, ...]
    figures: tuple[Figure, ...]
    screenshot: npt.NDArray[np.uint8]
    content_height: int
    truncated: bool

    @property
    def errors(self) -> tuple[ConsoleMessage, ...]:
        """The messages of level ``"error"``."""
        return tuple(m for m in self.messages if m.level == "error")

    @property
    def warnings(self) -> tuple[ConsoleMessage, ...]:
        """The messages of level ``"warning"``."""
        return tuple(m for m in self.messages if m.level == "warning")


def chromium_path() -> str | None:
    """The Chromium executable to run.

    ``$DOASIDO_CHROMIUM`` when set, else the first of chromium, chromium-browser, google-chrome and
    google-chrome-stable on ``PATH``.

    Returns:
        An absolute path, or ``None`` when none is found (or ``$DOASIDO_CHROMIUM`` names no executable).
    """
    env = os.environ.get("DOASIDO_CHROMIUM", "").strip()
    if env:
        return shutil.which(env)
    for name in _CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


@functools.lru_cache(maxsize=1)
def skip_reason() -> str | None:
    """Why the browser tests cannot run here, or ``None`` when a headless Chromium starts and answers.

    Launches Chromium once per process (0.5 s here; at most 20 s when it hangs) and caches the answer.

    Returns:
        ``None``, or a one-line reason fit for ``pytest.skip``.
    """
    if chromium_path() is None:
        if os.environ.get("DOASIDO_CHROMIUM", "").strip():
            return f"$DOASIDO_CHROMIUM={os.environ['DOASIDO_CHROMIUM']!r} is not an executable"
        return (
            "chromium is not installed (the set-up installs Debian's chromium package when run as root: "
            f"{INSTALL_HINT})"
        )
    try:
        with Browser(timeout_s=20.0):
            pass
    except (ChromiumError, OSError) as err:
        return f"headless chromium does not start: {err}"
    return None


class _Pipe:
    """The CDP transport: NUL-terminated JSON messages over two pipes, every read bounded by a deadline."""

    def __init__(self, read_fd: int, write_fd: int, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self._rfd = read_fd
        self._wfd = write_fd
        self._proc = proc
        self._log_path = log_path
        self._buf = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []

    def close(self) -> None:
        for fd in (self._rfd, self._wfd):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _died(self, what: str) -> ChromiumError:
        try:
            code: int | None = self._proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            code = None
        tail = _log_tail(self._log_path)
        status = "" if code is None else f" (exit code {code})"
        return ChromiumError(f"chromium {what}{status}{': ' + tail if tail else ''}")

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> int:
        self._next_id += 1
        msg: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        data = json.dumps(msg).encode() + b"\0"
        try:
            while data:
                n = os.write(self._wfd, data)
                data = data[n:]
        except (BrokenPipeError, OSError) as err:
            raise self._died(f"stopped reading commands ({err})") from err
        return self._next_id

    def read_message(self, deadline: float, what: str) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ChromiumTimeoutError(f"chromium: {what}: no answer in time")
            ready, _, _ = select.select([self._rfd], [], [], min(left, 1.0))
            if not ready:
                if self._proc.poll() is not None:
                    raise self._died(f"exited while waiting for {what}")
                continue
            chunk = os.read(self._rfd, 1 << 20)
            if not chunk:
                raise self._died(f"closed the pipe while waiting for {what}")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        parsed: dict[str, Any] = json.loads(raw)
        return parsed

    def call(
        self,
        method: str,
        params: dict[str, Any] | None = None,
        session: str | None = None,
        *,
        deadline: float,
    ) -> dict[str, Any]:
        """Send a command and wait for its answer, keeping the events that arrive meanwhile."""
        msg_id = self.send(method, params, session)
        while True:
            msg = self.read_message(deadline, method)
            if msg.get("id") == msg_id:
                if "error" in msg:
                    err = msg["error"]
                    raise ChromiumError(
                        f"chromium: {method} failed: {err.get('message')} ({err.get('data', '')})"
                    )
                result: dict[str, Any] = msg.get("result", {})
                return result
            if "method" in msg:
                self.events.append(msg)

    def take_events(self, session: str) -> list[dict[str, Any]]:
        """Remove and return the events of ``session`` received so far."""
        mine = [e for e in self.events if e.get("sessionId") == session]
        self.events = [e for e in self.events if e.get("sessionId") != session]
        return mine

    def wait_event(self, session: str, match: Any, deadline: float, what: str) -> dict[str, Any]:
        """Wait for an event of ``session`` for which ``match(event)`` is true; keep the others."""
        for e in self.events:
            if e.get("sessionId") == session and match(e):
                return e
        while True:
            msg = self.read_message(deadline, what)
            if "method" not in msg:
                continue
            self.events.append(msg)
            if msg.get("sessionId") == session and match(msg):
                return msg


def _log_tail(path: Path) -> str:
    """The last line of chromium's stderr that is not D-Bus noise ("" when none)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    useful = [ln.strip() for ln in lines if ln.strip() and "dbus" not in ln.lower()]
    return useful[-1][:300] if useful else ""


class Browser:
    """One headless Chromium process, driven over ``--remote-debugging-pipe``; a context manager.

    Args:
        executable: the browser; default :func:`chromium_path`.
        timeout_s: seconds allowed for the start and for each later command that has no own timeout.
    """

    def __init__(self, executable: str | None = None, *, timeout_s: float = 30.0) -> None:
        self._executable = executable
        self._timeout_s = timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._pipe: _Pipe | None = None
        self._tmp: str | None = None

    def __enter__(self) -> Browser:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Launch chromium and wait until it answers; raises :class:`ChromiumError` when it does not."""
        exe = self._executable or chromium_path()
        if exe is None:
            raise ChromiumError(f"chromium is not installed ({INSTALL_HINT})")
        self._tmp = tempfile.mkdtemp(prefix="doasido-chromium-")
        log_path = Path(self._tmp) / "stderr.log"
        args = [
            exe,
            "--headless",
            "--remote-debugging-pipe",
            f"--user-data-dir={Path(self._tmp) / 'profile'}",
            # Our own local files only; the sandbox cannot start as root or in many containers.
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--disable-dev-shm-usage",  # a container's /dev/shm is often 64 MB
            "--force-color-profile=srgb",
            "--force-device-scale-factor=1",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--mute-audio",
            "about:blank",
        ]
        # Pipe ends moved to fds >= 10 so that the child's dup2 onto 3 and 4 cannot overwrite one another.
        r_cmd, w_cmd = os.pipe()  # we write commands, chromium reads them on its fd 3
        r_evt, w_evt = os.pipe()  # chromium writes answers on its fd 4, we read them
        child_in = fcntl.fcntl(r_cmd, fcntl.F_DUPFD_CLOEXEC, 10)
        child_out = fcntl.fcntl(w_evt, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(r_cmd)
        os.close(w_evt)

        def place_fds() -> None:  # runs in the child between fork and exec
            os.dup2(child_in, 3)  # dup2 clears close-on-exec on the copy
            os.dup2(child_out, 4)

        try:
            with open(log_path, "wb") as log:
                self._proc = subprocess.Popen(
                    args,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=log,  # D-Bus and GPU noise; its last useful line goes into launch errors
                    preexec_fn=place_fds,
                    pass_fds=(3, 4),
                    close_fds=True,
                    start_new_session=True,
                )
        except (OSError, subprocess.SubprocessError) as err:
            os.close(w_cmd)
            os.close(r_evt)
            self.close()
            raise ChromiumError(f"cannot run {exe}: {err}") from err
        finally:
            os.close(child_in)
            os.close(child_out)
        self._pipe = _Pipe(r_evt, w_cmd, self._proc, log_path)
        try:
            self.version()
        except ChromiumTimeoutError as err:
            self.close()
            raise ChromiumTimeoutError(
                f"{exe} started but did not answer within {self._timeout_s:g} s"
            ) from err
        except BaseException:
            self.close()
            raise

    def _call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> Any:
        if self._pipe is None:
            raise ChromiumError("the browser is not running (use it as a context manager)")
        return self._pipe.call(method, params, session, deadline=time.monotonic() + self._timeout_s)

    def version(self) -> str:
        """The browser's product string, e.g. ``"Chrome/156.0.8078.149"`` (checks that it answers)."""
        return str(self._call("Browser.getVersion")["product"])

    def close(self) -> None:
        """Stop chromium (politely, then by force) and delete its temporary profile. Safe to call twice."""
        proc, pipe = self._proc, self._pipe
        self._proc = self._pipe = None
        if proc is not None:
            if pipe is not None and proc.poll() is None:
                with contextlib.suppress(ChromiumError, OSError):
                    pipe.send("Browser.close")
            try:
                proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(OSError):
                    os.killpg(
                        proc.pid, signal.SIGKILL
                    )  # its own session: renderer and zygote processes go too
                proc.kill()
                proc.wait(timeout=10.0)
        if pipe is not None:
            pipe.close()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def open_page(
        self,
        path_or_url: str | os.PathLike[str],
        *,
        width: int = 1280,
        height: int = 900,
        timeout_s: float = 60.0,
        figure_selector: str = DEFAULT_FIGURE_SELECTOR,
    ) -> PageResult:
        """Load a page, wait for it and its images, and collect messages, figures and a full-page screenshot.

        Args:
            path_or_url: a local HTML file, or a ``file:``/``http(s):``/``data:``/``about:`` URL.
            width: viewport width, CSS px; also the screenshot's width.
            height: viewport height, CSS px, while loading (the screenshot then spans the whole document).
            timeout_s: seconds for the whole page, load to screenshot.
            figure_selector: CSS selector of the figures to report.

        Returns:
            The page's :class:`PageResult`.

        Raises:
            FileNotFoundError: ``path_or_url`` is a path and no such file exists.
            ChromiumTimeoutError: the page or its images did not finish within ``timeout_s``.
            ChromiumError: chromium refused the URL or the selector, or died.
        """
        if self._pipe is None:
            raise ChromiumError("the browser is not running (use it as a context manager)")
        url = _to_url(path_or_url)
        pipe = self._pipe
        deadline = time.monotonic() + timeout_s
        ctx = pipe.call("Target.createBrowserContext", deadline=deadline)["browserContextId"]
        target = pipe.call(
            "Target.createTarget",
            {"url": "about:blank", "browserContextId": ctx, "width": width, "height": height},
            deadline=deadline,
        )["targetId"]
        try:
            session = pipe.call(
                "Target.attachToTarget", {"targetId": target, "flatten": True}, deadline=deadline
            )["sessionId"]
            return _Page(pipe, session, deadline, timeout_s).run(url, width, height, figure_selector)
        finally:
            if self._proc is not None and self._proc.poll() is None:
                end = time.monotonic() + 10.0
                with contextlib.suppress(ChromiumError):
                    pipe.call("Target.closeTarget", {"targetId": target}, deadline=end)
                    pipe.call("Target.disposeBrowserContext", {"browserContextId": ctx}, deadline=end)
                pipe.events.clear()


# A data: URI (the report embeds its figures) is shortened, so that a failing assert does not print megabytes.
_SHORT_SRC_JS = """(s => s.startsWith("data:") && s.length > 80
  ? s.slice(0, 40) + "...(" + s.length + " characters)" : s)"""

_FIGURES_JS = (
    """((sel, shortSrc) => {
  const sx = window.scrollX, sy = window.scrollY;
  return Array.from(document.querySelectorAll(sel)).map((e, i) => {
    const r = e.getBoundingClientRect();
    return {index: i, tag: e.tagName.toLowerCase(), id: e.id || "", alt: e.getAttribute("alt") || "",
            src: shortSrc(e.currentSrc || e.src || ""), nw: e.naturalWidth || 0, nh: e.naturalHeight || 0,
            complete: e.complete === undefined ? true : e.complete,
            x: r.left + sx, y: r.top + sy, w: r.width, h: r.height};
  });
})(%s, """
    + _SHORT_SRC_JS
    + ")"
)

_PENDING_JS = (
    "(shortSrc => Array.from(document.images).filter(i => !i.complete).map(i => shortSrc(i.src)))("
    + _SHORT_SRC_JS
    + ")"
)

_DECODE_JS = """Promise.all(Array.from(document.images).map(i =>
  i.complete && i.naturalWidth ? i.decode().catch(() => null) : null))
  .then(() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true)))))"""

_HEIGHT_JS = "Math.ceil(Math.max(document.documentElement.scrollHeight, document.body?.scrollHeight ?? 0))"


class _Page:
    """One page's session: the steps of :meth:`Browser.open_page`."""

    def __init__(self, pipe: _Pipe, session: str, deadline: float, timeout_s: float) -> None:
        self.pipe = pipe
        self.session = session
        self.deadline = deadline
        self.timeout_s = timeout_s
        self.messages: list[ConsoleMessage] = []

    def call(self, method: str, params: dict[str, Any] | None = None) -> dict[str, Any]:
        try:
            return self.pipe.call(method, params, self.session, deadline=self.deadline)
        except ChromiumTimeoutError as err:
            raise ChromiumTimeoutError(f"{err} (page timeout {self.timeout_s:g} s)") from err

    def evaluate(self, expression: str, *, await_promise: bool = False) -> Any:
        res = self.call(
            "Runtime.evaluate",
            {"expression": expression, "returnByValue": True, "awaitPromise": await_promise},
        )
        if "exceptionDetails" in res:
            det = res["exceptionDetails"]
            text = det.get("exception", {}).get("description") or det.get("text", "")
            raise ChromiumError(f"chromium: evaluating the harness's script failed: {text.splitlines()[0]}")
        return res["result"].get("value")

    def collect(self) -> None:
        for event in self.pipe.take_events(self.session):
            msg = _message_from_event(event)
            if msg is not None:
                self.messages.append(msg)

    def run(self, url: str, width: int, height: int, selector: str) -> PageResult:
        for domain in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.call(domain)
        self.call("Page.setLifecycleEventsEnabled", {"enabled": True})
        self.set_size(width, height)
        self.pipe.take_events(self.session)  # about:blank's events
        nav = self.call("Page.navigate", {"url": url})
        if nav.get("errorText"):
            raise ChromiumError(f"chromium cannot open {url}: {nav['errorText']}")
        loader = nav.get("loaderId")

        def loaded(e: dict[str, Any]) -> bool:
            if loader is None:
                return bool(e.get("method") == "Page.loadEventFired")
            p = e.get("params", {})
            return bool(
                e.get("method") == "Page.lifecycleEvent"
                and p.get("name") == "load"
                and p.get("loaderId") == loader
            )

        try:
            self.pipe.wait_event(self.session, loaded, self.deadline, f"the load event of {url}")
        except ChromiumTimeoutError as err:
            raise ChromiumTimeoutError(f"{url} did not finish loading within {self.timeout_s:g} s") from err

        # Lazy images load now wherever they are, so that every figure is fetched (also below 16384 px);
        # then a full-height viewport, until the document's height settles.
        content_h, truncated = height, False
        for _ in range(5):
            self.evaluate(
                "document.querySelectorAll('img[loading=lazy]').forEach(i => { i.loading = 'eager'; })"
            )
            self.wait_images(url)
            self.evaluate(_DECODE_JS, await_promise=True)
            doc_h = int(self.evaluate(_HEIGHT_JS))
            want = max(min(doc_h, _MAX_HEIGHT), 1)
            content_h, truncated = doc_h, doc_h > _MAX_HEIGHT
            if want == height:
                break
            height = want
            self.set_size(width, height)
        figures = tuple(_figure_from_js(d) for d in self.evaluate(_FIGURES_JS % json.dumps(selector)))
        title = str(self.evaluate("document.title") or "")
        shot = self.call("Page.captureScreenshot", {"format": "png", "fromSurface": True})
        image = cv2.imdecode(np.frombuffer(base64.b64decode(shot["data"]), np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise ChromiumError("chromium: the screenshot is not a readable PNG")
        self.evaluate("0")  # a round trip, so that messages logged up to the screenshot have arrived
        self.collect()
        return PageResult(
            url=url,
            title=title,
            messages=tuple(self.messages),
            figures=figures,
            screenshot=np.ascontiguousarray(image[..., :3]),
            content_height=content_h,
            truncated=truncated,
        )

    def set_size(self, width: int, height: int) -> None:
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
        )

    def wait_images(self, url: str) -> None:
        pending: list[str] = []
        while True:
            pending = list(self.evaluate(_PENDING_JS))
            if not pending:
                return
            if time.monotonic() + 0.05 >= self.deadline:
                raise ChromiumTimeoutError(
                    f"{url}: {len(pending)} image(s) still loading after {self.timeout_s:g} s: "
                    + ", ".join(pending[:3])
                )
            time.sleep(0.05)


def _figure_from_js(d: dict[str, Any]) -> Figure:
    return Figure(
        index=int(d["index"]),
        tag=str(d["tag"]),
        id=str(d["id"]),
        alt=str(d["alt"]),
        src=str(d["src"]),
        natural_width=int(d["nw"]),
        natural_height=int(d["nh"]),
        complete=bool(d["complete"]),
        box=Box(float(d["x"]), float(d["y"]), float(d["w"]), float(d["h"])),
    )


def _arg_text(arg: dict[str, Any]) -> str:
    if "value" in arg:
        v = arg["value"]
        return v if isinstance(v, str) else json.dumps(v)
    return str(arg.get("unserializableValue") or arg.get("description") or arg.get("type", ""))


def _message_from_event(event: dict[str, Any]) -> ConsoleMessage | None:
    method, p = event.get("method"), event.get("params", {})
    if method == "Runtime.consoleAPICalled":
        level = {"error": "error", "assert": "error", "warning": "warning"}.get(p.get("type", ""))
        if level is None:
            return None
        frames = (p.get("stackTrace") or {}).get("callFrames") or [{}]
        line = frames[0].get("lineNumber")
        return ConsoleMessage(
            source="console",
            level=level,
            text=" ".join(_arg_text(a) for a in p.get("args", [])),
            url=str(frames[0].get("url", "")),
            line=None if line is None else int(line) + 1,
        )
    if method == "Runtime.exceptionThrown":
        det = p.get("exceptionDetails", {})
        desc = (det.get("exception") or {}).get("description") or ""
        text = det.get("text", "")
        text = f"{text} {desc.splitlines()[0]}".strip() if desc else text
        line = det.get("lineNumber")
        return ConsoleMessage(
            source="exception",
            level="error",
            text=text,
            url=str(det.get("url", "")),
            line=None if line is None else int(line) + 1,
        )
    if method == "Log.entryAdded":
        entry = p.get("entry", {})
        if entry.get("level") not in ("error", "warning"):
            return None
        line = entry.get("lineNumber")
        return ConsoleMessage(
            source=str(entry.get("source", "other")),
            level=str(entry["level"]),
            text=str(entry.get("text", "")),
            url=str(entry.get("url", "")),
            line=None if line is None else int(line) + 1,
        )
    return None


def _to_url(path_or_url: str | os.PathLike[str]) -> str:
    if isinstance(path_or_url, str) and path_or_url.startswith(_URL_SCHEMES):
        return path_or_url
    path = Path(path_or_url).resolve()
    if not path.is_file():
        raise FileNotFoundError(f"no page at {path}")
    return path.as_uri()


def open_page(
    path_or_url: str | os.PathLike[str],
    *,
    width: int = 1280,
    height: int = 900,
    timeout_s: float = 60.0,
    figure_selector: str = DEFAULT_FIGURE_SELECTOR,
) -> PageResult:
    """Open one page in a fresh headless Chromium and close the browser again; see :meth:`Browser.open_page`.

    Args:
        path_or_url: a local HTML file, or a ``file:``/``http(s):``/``data:``/``about:`` URL.
        width: viewport and screenshot width, CSS px.
        height: viewport height while loading, CSS px.
        timeout_s: seconds for the page, load to screenshot; the browser's start gets ``max(timeout_s, 30)``.
        figure_selector: CSS selector of the figures to report.

    Returns:
        The page's :class:`PageResult`.
    """
    with Browser(timeout_s=max(timeout_s, 30.0)) as browser:
        return browser.open_page(
            path_or_url, width=width, height=height, timeout_s=timeout_s, figure_selector=figure_selector
        )


def crop(image: npt.NDArray[Any], box: Box, inset: int = 0) -> npt.NDArray[Any]:
    """The pixels of ``image`` inside ``box``.

    Args:
        image: (H, W, C) or (H, W) screenshot, any dtype.
        box: region, screenshot pixels.
        inset: pixels to drop on every side.

    Returns:
        A view, (h, w, C) or (h, w); empty when the box is outside the image.
    """
    rows, cols = box.pixel_slices(image.shape, inset)
    return image[rows, cols]


def region_is_blank(
    image: npt.NDArray[Any], box: Box | None = None, tol: float = 2.0, inset: int = 1
) -> bool:
    """Whether a region of a screenshot is one uniform colour (or has no pixels).

    Args:
        image: (H, W, 3) or (H, W) uint8 screenshot.
        box: the region, screenshot pixels; ``None`` for the whole image.
        tol: the largest per-channel standard deviation, in 0..255 levels, that still counts as uniform.
        inset: pixels dropped on every side of ``box`` first (its edges blend with the background).

    Returns:
        True when every channel's standard deviation over the region is below ``tol``, or the region is empty.
    """
    pixels = image if box is None else crop(image, box, inset)
    if pixels.size == 0:
        return True
    flat = pixels.reshape(-1, pixels.shape[-1] if pixels.ndim == 3 else 1).astype(np.float64)
    return bool(float(flat.std(axis=0).max()) < tol)


def page_is_blank(image: npt.NDArray[Any], tol: float = 2.0) -> bool:
    """Whether a whole screenshot is one uniform colour; see :func:`region_is_blank`.

    Args:
        image: (H, W, 3) or (H, W) uint8 screenshot.
        tol: the largest per-channel standard deviation, 0..255 levels.

    Returns:
        True when the screenshot shows nothing but its background.
    """
    return region_is_blank(image, None, tol)
