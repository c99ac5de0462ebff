"""The headset gateway: Zenoh events in, the headset page and a websocket out.

One ``websockets`` server on one port (127.0.0.1 by default) serves the static page
(``GET /``, ``/headset.js``) and the websocket (``/ws``). Events come only from an
``EventFollower`` (``bridges.follow``): what it accepted, in seq order, exactly once,
is numbered ``n = 0, 1, 2 ...`` (gap-free) and kept, so a page that joins late or
reconnects sends ``{"type": "resume", "after": n}`` and gets every event after its
last one, then the live ones. After that a page may send reports (where it placed the
grid, what it drew): the gateway checks each against its contract, stamps it with its
clock, signs it with the headset host's key and puts it on
``lfd/<session>/headset/{calibration,drew}``; the service records it, and the recorded
calibration comes back as an event. The protocol is in ``PROTOCOL.md`` beside this file.

Threads: Zenoh callbacks hand each accepted event to the server's asyncio loop
(``call_soon_threadsafe``); the list of messages is only touched on that loop, so a
connection's backlog and its live queue never overlap or miss one.
"""

from __future__ import annotations

import asyncio
import hmac
import secrets
import threading
import time
from collections import Counter
from collections.abc import Callable
from http import HTTPStatus
from importlib.resources import files
from urllib.parse import parse_qs, urlsplit

import zenoh
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from lfdlog.errors import InvalidInputError
from lfdlog.events import Event, SessionEnded
from lfdlog.headset import sign_report
from lfdlog.signing import HostKey
from lfdlog.wire import DropReason, HeadsetCalibration, HeadsetRefusals, WireError, encode_message, report_bytes

from ..checks import plain_page_problem
from ..follow import EventFollower
from ..keys import Keys
from ..endpoints import is_loopback
from .reports import HEADSET_BURST, HEADSET_RATE_HZ, RateBound
from .messages import hello_message, page_message, parse_report, parse_resume_request, refused_message

STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/index.html": ("index.html", "text/html; charset=utf-8"), "/headset.js": ("headset.js", "text/javascript; charset=utf-8")}
MAX_CLIENT_MESSAGE = 4096  # bytes: a client sends a resume request, then small reports
QUEUE_LIMIT = 10_000  # messages waiting for one slow client before it is dropped (it resumes)
GOING_AWAY = ""  # queued to every client when the gateway stops (None: too slow, resume)


def static_text(name: str) -> str:
    """A file of the page, from the package data."""
    return (files(__package__) / "static" / name).read_text(encoding="utf-8")


MAX_PAGES = 1000  # page ids remembered (each a few dozen bytes)
REFUSALS_EVERY_S = 0.5  # s between summaries of the refusals (only when they changed)


class HeadsetGateway:
    """Follows one session's events on ``zs`` and serves them to headset pages on
    ``host:port`` (port 0: any free one, see ``port`` once ``start`` returned)."""

    def __init__(self, zs, keys: Keys, host: str = "127.0.0.1", port: int = 8765, ssl=None, log: Callable[[str], None] = print, key: HostKey | None = None) -> None:
        if key is not None and ssl is None and not is_loopback(host):
            raise InvalidInputError(plain_page_problem(host))
        self.zs, self.keys, self.host, self.ssl, self.log = zs, keys, host, ssl, log
        self.key = key  # the headset host's key: it signs the pages' reports (None: reports are refused)
        # Only a page opened with this token in its address (``headset_url``: the link the
        # headset is given) may report; any other page on the port only watches.
        self.report_token = secrets.token_urlsafe(18)
        self.reports_sent: Counter[str] = Counter()
        self.reports_refused: Counter[str] = Counter()
        self._refusals_sent: dict[str, int] = {}
        self._report_t_ns = 0
        # One headset per session: of the open pages with the report token, only the one
        # opened last reports (a reload takes over at once, before the old connection
        # times out); an earlier one is told so and only watches, and reports again when
        # the later one closes. A page's reconnects keep the place it had when it was
        # first seen (its resume names the page), so two open pages do not take turns.
        self._reporting: dict[int, int] = {}  # loop thread only: open reporting connection -> its page's place
        self._page_place: dict[str, int] = {}  # page id -> place (order first seen), the latest MAX_PAGES
        self._n_places = self._n_connections_reporting = 0
        self.port = port
        self.messages: list[str] = []  # loop thread only
        self.clients: set[asyncio.Queue[str | None]] = set()
        self.ended = threading.Event()
        self.n_connections = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Server | None = None
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._pages = {path: (static_text(name), mime) for path, (name, mime) in STATIC.items()}
        self.follower: EventFollower | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self, catch_up_timeout_s: float = 30.0) -> None:
        """Serve in a background thread, then follow the session (history first)."""
        self._thread = threading.Thread(target=self._serve_forever, name="headset-gateway", daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0) or self._server is None:
            raise OSError(f"the headset gateway could not listen on {self.host}:{self.port}")
        self.follower = EventFollower(self.zs, self.keys, self._on_event, self.log, name="headset")
        self.token = self.zs.liveliness().declare_token(self.keys.alive("headset"))
        self.follower.start_catch_up(catch_up_timeout_s)

    @property
    def url(self) -> str:
        """The page for anyone who watches (a coordinator): it reports nothing."""
        scheme = "https" if self.ssl else "http"
        return f"{scheme}://{self.host}:{self.port}/"

    @property
    def headset_url(self) -> str:
        """The page for the headset itself: with the report token, its reports are signed."""
        return f"{self.url}?role=headset&token={self.report_token}"

    def _may_report(self, path: str) -> bool:
        token = parse_qs(urlsplit(path).query).get("token", [""])[0]
        return hmac.compare_digest(token.encode(), self.report_token.encode())

    def _serve_forever(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._open())
        except OSError as exc:
            self.log(f"headset: cannot listen on {self.host}:{self.port}: {exc}")
            self._ready.set()
            return
        self._ready.set()
        loop.run_until_complete(self._server.wait_closed())  # type: ignore[union-attr]
        loop.close()

    async def _open(self) -> None:
        self._server = await serve(
            self._handle, self.host, self.port, process_request=self._http, max_size=MAX_CLIENT_MESSAGE, ssl=self.ssl, ping_interval=5, ping_timeout=10,
            close_timeout=2,
        )
        self.port = self._server.sockets[0].getsockname()[1]
        self._summary = asyncio.ensure_future(self._publish_refusals())

    def close(self) -> None:
        if self.follower is not None:
            self.token.undeclare()
            self.follower.close()
        loop = self._loop
        if loop is not None and self._server is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._shutdown)
        if self._thread is not None:
            self._thread.join(5.0)

    def _shutdown(self) -> None:
        try:
            self.send_refusals()  # the last count, before the gateway goes
        except Exception as exc:  # noqa: BLE001 - Zenoh closed already: the service has the last periodic count
            self.log(f"headset: could not send the last refusal counts: {type(exc).__name__}: {exc}")
        self._summary.cancel()
        for q in list(self.clients):
            q.put_nowait(GOING_AWAY)
        self._server.close()  # type: ignore[union-attr]

    # ------------------------------------------------------------------ events in

    def _on_event(self, event: Event) -> None:
        """Zenoh's thread: hand the accepted event to the loop (in order)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._add, event)
        if isinstance(event, SessionEnded):
            self.ended.set()

    def _add(self, event: Event) -> None:
        try:
            text = page_message(event, len(self.messages))
        except (ValueError, TypeError) as exc:  # a bug on our side: say so, keep serving
            self.log(f"headset: could not forward {event.kind} seq {event.seq}: {exc}")
            return
        if text is None:
            return
        self.messages.append(text)
        for q in list(self.clients):
            if q.qsize() >= QUEUE_LIMIT:
                self.clients.discard(q)
                q.put_nowait(None)  # too slow: close it, the page resumes
            else:
                q.put_nowait(text)

    # ------------------------------------------------------------------ pages out

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        if request.path.split("?", 1)[0] == "/ws":
            # A browser names the page that opens a websocket: only this gateway's own page
            # (same host and port) may, so another site the teacher visits cannot read or report.
            origin, host = request.headers.get("Origin"), request.headers.get("Host", "")
            if origin is not None and urlsplit(origin).netloc != host:
                return connection.respond(HTTPStatus.FORBIDDEN, f"websocket from another origin ({origin[:80]}) refused\n")
            return None  # the websocket handshake goes on
        page = self._pages.get(request.path.split("?", 1)[0])
        if page is None:
            return connection.respond(HTTPStatus.NOT_FOUND, "not found: the headset page is at /\n")
        text, mime = page
        response = connection.respond(HTTPStatus.OK, text)
        del response.headers["Content-Type"]
        response.headers["Content-Type"] = mime
        response.headers["Cache-Control"] = "no-store"
        return response

    async def _handle(self, ws: ServerConnection) -> None:
        self.n_connections += 1
        await ws.send(hello_message(self.keys.session, len(self.messages)))
        try:
            after, page = parse_resume_request(await asyncio.wait_for(ws.recv(), 10.0))
        except (ValueError, TimeoutError) as exc:
            await ws.close(1008, f"bad resume request: {exc}"[:120])
            return
        except ConnectionClosed:
            return
        # No await between the snapshot and the registration: nothing slips between them.
        q: asyncio.Queue[str | None] = asyncio.Queue()
        backlog = self.messages[after + 1 :]
        self.clients.add(q)
        closed = asyncio.ensure_future(ws.wait_closed())
        may_report = self._may_report(ws.request.path if ws.request else "")
        reporter = 0
        if may_report:
            self._n_connections_reporting += 1
            reporter = self._n_connections_reporting
            self._reporting[reporter] = self._place_of(page)
        reader = asyncio.ensure_future(self._read_reports(ws, may_report, reporter))
        try:
            for text in backlog:
                await ws.send(text)
            while True:
                # Wait for the next message or the client leaving, whichever comes first.
                get = asyncio.ensure_future(q.get())
                done, _ = await asyncio.wait({get, closed}, return_when=asyncio.FIRST_COMPLETED)
                if get not in done:
                    get.cancel()
                    return
                text = get.result()
                if text is None:
                    await ws.close(1013, "too far behind: resume")
                    return
                if text == GOING_AWAY:
                    await ws.close(1001, "the gateway stops")
                    return
                await ws.send(text)
        except ConnectionClosed:
            pass
        finally:
            closed.cancel()
            reader.cancel()
            self.clients.discard(q)
            self._reporting.pop(reporter, None)  # an earlier page with the token reports again

    # ------------------------------------------------------------------ refusals out

    async def _publish_refusals(self) -> None:
        """Tell the service the refusals by reason (it records them in ``SessionEnded``)
        whenever they changed, at most every ``REFUSALS_EVERY_S``."""
        while True:
            await asyncio.sleep(REFUSALS_EVERY_S)
            try:
                self.send_refusals()
            except Exception as exc:  # noqa: BLE001 - Zenoh closing under us: the next try says so
                self.log(f"headset: could not send the refusal counts: {type(exc).__name__}: {exc}")

    def send_refusals(self) -> bool:
        """Put the signed ``HeadsetRefusals`` if the counts changed since the last one
        (without a key nothing is signed and nothing sent: the service would refuse it)."""
        counts = dict(sorted((k, v) for k, v in self.reports_refused.items() if v))
        if self.key is None or counts == self._refusals_sent:
            return False
        self._report_t_ns = max(time.time_ns(), self._report_t_ns + 1)
        msg = HeadsetRefusals(t_ns=self._report_t_ns, refused=counts)
        msg = msg.model_copy(update={"signature": self.key.sign(report_bytes(self.keys.session, msg))})
        self.zs.put(self.keys.headset_refused, encode_message(msg), congestion_control=zenoh.CongestionControl.BLOCK)
        self._refusals_sent = counts
        return True

    # ------------------------------------------------------------------ reports in

    async def _read_reports(self, ws: ServerConnection, may_report: bool = False, reporter: int = 0) -> None:
        """The page's reports (calibration, what it drew): checked, stamped, signed
        with the headset host's key and put on Zenoh for the service to record; each
        connection within the service's rate bound (a flood stops here). Only a page
        opened with the report token (``headset_url``) may report, and of those only
        the latest open one (``reporter``: its id, 0 for a page that reconnected
        watching): two headsets would mix their reports."""
        bound = RateBound(HEADSET_BURST, HEADSET_RATE_HZ)
        try:
            async for text in ws:
                if not may_report and self.key is not None:  # (without a key, report() says so)
                    self.reports_refused[DropReason.NOT_HEADSET.value] += 1
                    await ws.send(refused_message("report", DropReason.NOT_HEADSET.value,
                                                  "this page was not opened with the headset's link (its report token): it only watches"))
                    continue
                if may_report and reporter != self._reporter():
                    self.reports_refused[DropReason.SUPERSEDED.value] += 1
                    await ws.send(refused_message("report", DropReason.SUPERSEDED.value,
                                                  "another page opened with the headset's link connected later and reports now: this one only watches"))
                    continue
                if not bound.take():
                    self.reports_refused[DropReason.RATE_LIMITED.value] += 1
                    await ws.send(refused_message("report", DropReason.RATE_LIMITED.value, f"more than {HEADSET_BURST} reports at once or {HEADSET_RATE_HZ:g} a second"))
                    continue
                try:
                    reply = self.report(text)
                except Exception as exc:  # noqa: BLE001 - a bug on our side must not stop this page's reports
                    self.reports_refused[DropReason.INTERNAL_ERROR.value] += 1
                    self.log(f"headset: could not send a report on: {type(exc).__name__}: {exc}")
                    reply = refused_message("report", DropReason.INTERNAL_ERROR.value, f"{type(exc).__name__}: {exc}")
                if reply is not None:
                    await ws.send(reply)
        except ConnectionClosed:
            pass

    def _place_of(self, page: str | None) -> int:
        """The place of a page among those opened with the token: the order it was first
        seen in (a page that names no id is new each time)."""
        if page is not None and page in self._page_place:
            return self._page_place[page]
        self._n_places += 1
        if page is not None:
            self._page_place[page] = self._n_places
            while len(self._page_place) > MAX_PAGES:
                self._page_place.pop(next(iter(self._page_place)))
        return self._n_places

    def _reporter(self) -> int | None:
        """The open reporting connection whose page was opened last (None: none open)."""
        return max(self._reporting, key=lambda c: (self._reporting[c], c), default=None)

    def report(self, text: str | bytes) -> str | None:
        """Send one report frame on; the ``refused`` frame for the page when it breaks
        its contract (or this gateway has no key), else None."""
        what = "report"
        try:
            self._report_t_ns = max(time.time_ns(), self._report_t_ns + 1)  # strictly increasing: the service refuses replays
            msg = parse_report(text, self._report_t_ns)
            what = "calibrated" if isinstance(msg, HeadsetCalibration) else "drew"
            if self.key is None:
                raise WireError(DropReason.NOT_HEADSET, "this gateway has no headset key (--key): reports are not sent on")
        except WireError as exc:
            self.reports_refused[exc.reason.value] += 1
            self.log(f"headset: refused a page's {what} ({exc.reason.value}): {exc}")
            return refused_message(what, exc.reason.value, str(exc))
        signed = sign_report(self.key, self.keys.session, msg)
        key = self.keys.headset_calibration if what == "calibrated" else self.keys.headset_drew
        self.zs.put(key, encode_message(signed), congestion_control=zenoh.CongestionControl.BLOCK)  # a lost report would read as not drawn
        self.reports_sent[what] += 1
        return None
