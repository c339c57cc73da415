"""What the router's access-control list denied, counted from Zenoh's trace of its decisions.

The eclipse-zenoh wheel is built without Zenoh's ``stats`` feature, so the router keeps no
count of what its access-control list drops; but Zenoh traces every decision of the list
(target :data:`ACL_TARGET`, level trace): ``<zid> on <subject> is unauthorized to Put (ingress)
on <key>``, or ``Using cached result: <zid> is unauthorized to ...`` for a key expression
the sender declared. :class:`DenialCounter` reads those lines and counts the denials by
identity (the certificate's common name), message and key.

One trap: when a sender declares a key expression, Zenoh works out and caches the verdict of
every message type for it at once (``ACL (ingress): caching permissions for `key` ...``,
then one decision line per type, consecutive on the same thread), and those lines are not
messages. A batch names each type once, so it goes on while that thread writes denials on
that key of types not yet in it, and ends at its first other denial or batch. (Lines of allowed
messages are passed over unread, as the bulk of the trace: a later denial on the batch's key
is of a type the batch denied, so it is never taken for part of the batch.) Pure: lines in,
counts out.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_CACHING = re.compile(r"ACL \((ingress|egress)\): caching permissions for `(.+)` \.\.\.\s*$")
_DECISION = re.compile(
    r"(?P<cached>Using cached result: )?(?P<zid>[0-9a-f]+)(?: on (?P<subject>\S+))? is "
    r"(?P<verdict>un)?authorized to (?P<what>.+?) \((?P<flow>ingress|egress)\) on (?P<key>.+?)\s*$")
_UNMATCHED = re.compile(r"(?P<zid>[0-9a-f]+) did not match any configured ACL subject")
_COMMON_NAME = re.compile(r"CertCommonName\(([^)]*)\)")


@dataclass
class _Batch:
    flow: str
    key: str
    seen: set[str] = field(default_factory=set)


class DenialCounter:
    """Counts denials from Zenoh's access-control trace lines, one :meth:`feed` per line."""

    def __init__(self) -> None:
        self.total = 0
        self.by_identity: Counter[str] = Counter()
        self.by_kind: Counter[tuple[str, str, str]] = Counter()  # (identity, message, key)
        self.unmatched_sessions = 0  # sessions whose certificate names no identity of the list
        self.lines = 0  # of the list's trace read, denials or not: what counting costs
        self.last: dict | None = None  # the newest denial
        self._identity_of_zid: dict[str, str] = {}
        self._batch: dict[str, _Batch] = {}  # thread -> the cache batch it is writing

    def feed(self, line: str) -> tuple[str, str, str] | None | bool:
        """Take one line of Zenoh's log. Returns ``False`` for a line that is not the
        access-control list's (the caller passes it on), the ``(identity, message, key)`` of a
        denial counted now, or ``None`` for any other line of the list."""
        text = _ANSI.sub("", line) if "\x1b" in line else line
        at = text.find(ACL_TARGET)
        if at < 0:
            return False
        self.lines += 1
        if "unauthorized" not in text and "caching" not in text and "did not match" not in text:
            return None  # an allowed message: most lines, and nothing to count (see below)
        head, body = text[:at], text[at + len(ACL_TARGET):].lstrip(": ")
        thread = _THREAD.search(head)
        tid = thread.group(1) if thread else ""
        batch = self._batch.pop(tid, None)  # put back below while the line continues it
        m = _CACHING.search(body)
        if m:
            self._batch[tid] = _Batch(m.group(1), m.group(2))
            return None
        m = _UNMATCHED.search(body)
        if m:
            self.unmatched_sessions += 1
            self._identity_of_zid[m.group("zid")] = f"unknown:{m.group('zid')}"
            return None
        m = _DECISION.search(body)
        if not m:
            return None
        zid, flow, what, key = m.group("zid"), m.group("flow"), m.group("what"), m.group("key")
        if key.startswith("Some(") and key.endswith(")"):  # an undeclaration's optional key
            key = key[5:-1]
        name = _COMMON_NAME.search(m.group("subject") or "")
        if name:
            self._identity_of_zid[zid] = name.group(1)
        if (batch is not None and not m.group("cached") and batch.flow == flow
                and batch.key == key and what not in batch.seen):
            batch.seen.add(what)  # the cache's verdict for this type, not a message
            self._batch[tid] = batch
            return None
        if not m.group("verdict"):
            return None
        identity = self._identity_of_zid.get(zid, f"unknown:{zid}")
        kind = (identity, what, key)
        self.total += 1
        self.by_identity[identity] += 1
        self.by_kind[kind] += 1
        self.last = {"identity": identity, "message": what, "flow": flow, "key": key}
        return kind

    def snapshot(self) -> dict:
        """The counts as JSON-able fields: total, by identity, by identity + message + key
        (``"perception Put doorway/tb3/nav/cmd_vel": 3``), the newest denial."""
        return {"total": self.total, "by_identity": dict(sorted(self.by_identity.items())),
                "by_kind": {" ".join(k): n for k, n in sorted(self.by_kind.items())},
                "unmatched_sessions": self.unmatched_sessions, "last": self.last,
                "trace_lines": self.lines}
