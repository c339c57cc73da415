"""Counting the access-control list's denials from Zenoh's trace (shared.acl_denials): lines in
the format eclipse-zenoh 1.10 writes (taken from a router's log, the zenoh id shortened);
the counts are what a client sent, not what Zenoh's key-expression cache wrote."""

from __future__ import annotations

from shared.acl_denials import DenialCounter

ZID = "8faeaffeb13a8595"
T13 = "2026-12-17T15:44:27.022970Z TRACE rx-1 ThreadId(13) zenoh::net::routing::interceptor::access_control: "
T12 = T13.replace("rx-1 ThreadId(13)", "rx-0 ThreadId(12)")
SUBJECT = f"{ZID} on Interface(lo)+CertCommonName(perception)+Transport(Tls)+{ZID}"
CACHE_TYPES = [("un", "Query"), ("un", "Reply"), ("un", "Put"), ("un", "Delete"),
               ("", "Declare/Undeclare Subscriber"), ("un", "Declare/Undeclare Queryable"),
               ("un", "Declare/Undeclare Liveliness Token"), ("un", "Liveliness Query"),
               ("", "Declare Liveliness Subscriber")]


def cache_batch(prefix: str, key: str, flow: str = "ingress") -> list[str]:
    lines = [f"{prefix}ACL ({flow}): caching permissions for `{key}` ..."]
    for verdict, what in CACHE_TYPES:
        lines.append(f"{prefix}{SUBJECT} is {verdict}authorized to {what} ({flow}) on {key}")
    return lines


def decision(prefix: str, what: str, key: str, denied: bool = True, cached: bool = False) -> str:
    who = f"Using cached result: {ZID}" if cached else SUBJECT
    return f"{prefix}{who} is {'un' if denied else ''}authorized to {what} (ingress) on {key}"


def feed_all(lines: list[str]) -> tuple[DenialCounter, list]:
    counter = DenialCounter()
    return counter, [counter.feed(line + "\n") for line in lines]


def test_a_declared_key_counts_its_messages_not_its_cache():
    cmd = "doorway/tb3/nav/cmd_vel"
    lines = cache_batch(T13, cmd) + [f"{T13}ACL (egress): caching permissions for `{cmd}` ..."]
    lines += [decision(T13, "Put", cmd, cached=True)] * 3  # a declared publisher's three puts
    lines += [decision(T13, "Put", cmd)] * 2  # then two puts naming the key: not cached
    counter, results = feed_all(lines)
    assert counter.total == 5
    assert counter.snapshot()["by_kind"] == {f"perception Put {cmd}": 5}
    assert results[:11] == [None] * 11  # the batch: eight denied types, none counted
    assert results[11:] == [("perception", "Put", cmd)] * 5


def test_puts_queries_tokens_and_queryables_by_identity_and_key():
    goal, reset, alive = "doorway/tb3/scheduler/goal", "doorway/tb3/sim/reset", "doorway/tb3/navigator/alive"
    lines = [decision(T13, "Put", goal), decision(T13, "Put", goal),
             decision(T13, "Put", "doorway/tb3/perception/detections", denied=False),
             decision(T13, "Query", reset)]
    lines += cache_batch(T12, alive) + [decision(T12, "Liveliness Token", alive, cached=True)]
    lines += cache_batch(T13, reset) + [decision(T13, "Declare Queryable", reset, cached=True)]
    counter, _ = feed_all(lines)
    snap = counter.snapshot()
    assert snap["total"] == 5 and snap["by_identity"] == {"perception": 5}
    assert snap["by_kind"] == {
        f"perception Declare Queryable {reset}": 1, f"perception Liveliness Token {alive}": 1,
        f"perception Put {goal}": 2, f"perception Query {reset}": 1}
    assert snap["last"] == {"identity": "perception", "message": "Declare Queryable",
                            "flow": "ingress", "key": reset}


def test_batches_on_two_threads_interleave():
    cmd, goal = "doorway/tb3/nav/cmd_vel", "doorway/tb3/scheduler/goal"
    a, b = cache_batch(T13, cmd), cache_batch(T12, goal)
    lines = [line for pair in zip(a, b) for line in pair]  # line by line, alternating
    lines += [decision(T13, "Put", cmd), decision(T12, "Put", goal, cached=True)]
    counter, _ = feed_all(lines)
    assert counter.snapshot()["by_kind"] == {f"perception Put {cmd}": 1, f"perception Put {goal}": 1}


def test_other_lines_pass_through_and_colours_are_ignored():
    counter = DenialCounter()
    error = "2026-12-17T15:44:28.026051Z ERROR rx-1 ThreadId(13) zenoh::net::routing::hat::broker::token: Unknown token id=2\n"
    assert counter.feed(error) is False
    assert counter.feed("2026-12-17 15:44:24,496 router INFO shared.service: router alive\n") is False
    coloured = decision(T13, "Put", "doorway/tb3/sim/frame").replace("TRACE", "\x1b[35mTRACE\x1b[0m").replace(
        "zenoh::net", "\x1b[2mzenoh::net").replace("access_control:", "access_control\x1b[0m\x1b[2m:\x1b[0m")
    assert counter.feed(coloured + "\n") == ("perception", "Put", "doorway/tb3/sim/frame")
    assert counter.feed(f"{T13}Access control is enabled\n") is None
    assert counter.total == 1


def test_a_session_matching_no_subject_is_counted_under_its_zenoh_id():
    counter = DenialCounter()
    other = "0123abcd"
    counter.feed(f"{T13}{other} did not match any configured ACL subject. Default permission "
                 "`Deny` will be applied on all messages\n")
    counter.feed(f"{T13}Using cached result: {other} is unauthorized to Put (ingress) on doorway/tb3/nav/cmd_vel\n")
    counter.feed(f"{T13}Using cached result: ffff is unauthorized to Put (ingress) on doorway/tb3/nav/cmd_vel\n")
    snap = counter.snapshot()
    assert snap["unmatched_sessions"] == 1
    assert snap["by_identity"] == {f"unknown:{other}": 1, "unknown:ffff": 1}
