"""What the session service records of the headset's reports (``lfdlog.wire``'s
``HeadsetCalibration`` and ``HeadsetDrawReport``, after their contracts held).

``ReportGate.check`` turns an accepted report into its event (``HeadsetCalibrated``,
``HeadsetDrew``) or raises: ``WireError`` with the reason the service counts
(``not_headset``: unsigned, or not signed by the session's headset key;
``rate_limited``; ``replayed``), ``InvalidInputError`` for a drawing that names events
this session did not publish. Signatures cost ~0.3 ms each, so they are checked within a
bound of their own: a flood of forgeries is refused unchecked.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

from lfdlog.errors import InvalidInputError
from lfdlog.events import HeadsetCalibrated, HeadsetDrew
from lfdlog.headset import report_event
from lfdlog.signing import check_signature
from lfdlog.wire import DropReason, HeadsetCalibration, HeadsetDrawReport, WireError, report_bytes

# Reports recorded (calibrations and drawings together): a burst of this many, then this many a second.
HEADSET_BURST, HEADSET_RATE_HZ = 30, 10.0
VERIFY_BURST, VERIFY_RATE_HZ = 100, 50.0  # signature checks, forged or not
# What a drawing may refer to, per field of HeadsetDrawReport.
DRAWN_REFS = {"evaluation_seq": "PolicyEvaluated", "entropy_seq": "EntropyMapComputed", "suggestion_seq": "GuidanceSuggested"}


class RateBound:
    """A token bucket: ``take()`` is True at most ``burst`` times at once and
    ``rate_hz`` times a second on average."""

    def __init__(self, burst: int, rate_hz: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.burst, self.rate_hz, self.clock = burst, rate_hz, clock
        self.tokens, self.at = float(burst), clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate_hz)
        self.at = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class ReportGate:
    """The service's check of one session's headset reports; ``public_key`` (hex) is the
    headset host's (None: every report is refused)."""

    def __init__(self, session_id: str, public_key: str | None) -> None:
        self.session_id, self.public_key = session_id, public_key
        self.recorded = RateBound(HEADSET_BURST, HEADSET_RATE_HZ)
        self.verified = RateBound(VERIFY_BURST, VERIFY_RATE_HZ)
        # The last accepted report's headset time per report type (Zenoh keeps the order
        # of puts on one key, not across keys).
        self.last_t_ns: dict[type, int] = {}

    def check(self, msg: HeadsetCalibration | HeadsetDrawReport, kinds: Mapping[int, str]) -> HeadsetCalibrated | HeadsetDrew:
        """The event recording ``msg``; ``kinds`` maps the seq of each event the session
        published to its kind (what a drawing may name)."""
        name = type(msg).__name__
        if self.public_key is None:
            raise WireError(DropReason.NOT_HEADSET, "no headset key was given to the service (--headset-key): headset reports are refused")
        if not msg.signature:
            raise WireError(DropReason.NOT_HEADSET, f"an unsigned {name}")
        if not self.verified.take():
            raise WireError(DropReason.RATE_LIMITED, f"more than {VERIFY_BURST} signed headset reports at once or {VERIFY_RATE_HZ:g} a second to check")
        if not check_signature(self.public_key, report_bytes(self.session_id, msg), msg.signature):
            raise WireError(DropReason.NOT_HEADSET, f"a {name} not signed by the session's headset key")
        last = self.last_t_ns.get(type(msg), -1)
        if msg.t_ns <= last:
            raise WireError(DropReason.REPLAYED, f"a {name} of headset time {msg.t_ns}, not after the last one accepted ({last})")
        if not self.recorded.take():
            raise WireError(DropReason.RATE_LIMITED, f"more than {HEADSET_BURST} headset reports at once or {HEADSET_RATE_HZ:g} a second")
        if isinstance(msg, HeadsetDrawReport):
            wrong = [f"{field} {ref} is not a {kind} of this session" for field, kind in DRAWN_REFS.items()
                     if (ref := getattr(msg, field)) is not None and kinds.get(ref) != kind]
            if msg.seq not in kinds:
                wrong.append(f"seq {msg.seq} is no event this session published")
            if wrong:
                raise InvalidInputError("; ".join(wrong))
        self.last_t_ns[type(msg)] = msg.t_ns
        return report_event(msg, self.public_key)
