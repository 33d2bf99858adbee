"""Connection strings and the transports behind them, on real sockets and a real pty."""

import os
import select
import selectors
import socket
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from chaoslink.protocol import Endpoint
from chaoslink.transport import Address, StreamTransport, TransportError, UdpTransport, parse


def _frame(seq_endpoint: Endpoint) -> bytes:
    return seq_endpoint.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))


def _read(transport, want: int, timeout: float = 5.0) -> list:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < want and time.monotonic() < deadline:
        got.extend(transport.read())
        time.sleep(0.01)
    return got


@pytest.mark.parametrize("text, address", [
    ("udpin:127.0.0.1:14560", Address("udpin", "127.0.0.1", 14560)),
    ("udpout:10.0.0.2:14550", Address("udpout", "10.0.0.2", 14550)),
    ("tcp:localhost:5760", Address("tcp", "localhost", 5760)),
    ("/dev/ttyUSB0,921600", Address("serial", device="/dev/ttyUSB0", baud=921600)),
    ("/dev/ttyACM0", Address("serial", device="/dev/ttyACM0", baud=57600)),
])
def test_connection_strings_users_know(text, address):
    assert parse(text) == address
    assert parse(str(address)) == address


@pytest.mark.parametrize("text, words", [
    ("udp:127.0.0.1:14550", "bad connection string"), ("udpin:14550", "bad connection string"),
    ("tcp:host:port", "bad connection string"), ("udpin:127.0.0.1:70000", "out of range"),
    ("/dev/ttyUSB0,fast", "bad baud rate")])
def test_bad_connection_strings_say_what_to_write(text, words):
    with pytest.raises(TransportError, match=words):
        parse(text)


def test_udpin_answers_every_peer_that_spoke_and_udpout_talks_to_its_target():
    server = UdpTransport(parse("udpin:127.0.0.1:0"))
    a = UdpTransport(parse(f"udpout:127.0.0.1:{server.port}"))
    b = UdpTransport(parse(f"udpout:127.0.0.1:{server.port}"))
    try:
        ea, eb, es = Endpoint(1), Endpoint(2), Endpoint(3)
        a.send(_frame(ea))
        b.send(_frame(eb))
        got = _read(server, 2)
        assert len(got) == 2 and {peer[1] for _, peer in got} == {a.port, b.port}
        server.send(_frame(es))  # no peer named: every peer that has spoken
        assert len(_read(a, 1)) == 1 and len(_read(b, 1)) == 1
        server.send(_frame(es), got[0][1])  # one peer
        time.sleep(0.05)
        assert len(a.read()) + len(b.read()) == 1
    finally:
        for t in (server, a, b):
            t.close()


class _CountingSocket:
    """A real socket whose failed receives are counted."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock, self.failed = sock, 0

    def recvfrom(self, size: int):
        try:
            return self.sock.recvfrom(size)
        except BlockingIOError:
            self.failed += 1
            raise

    def __getattr__(self, name: str):
        return getattr(self.sock, name)


def test_a_wake_up_reads_every_queued_datagram_without_a_failed_receive():
    server = UdpTransport(parse("udpin:127.0.0.1:0"))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    counting = server.sock = _CountingSocket(server.sock)
    selector = selectors.DefaultSelector()
    selector.register(server.fileno(), selectors.EVENT_READ)
    try:
        target = ("127.0.0.1", server.port)
        sender.sendto(b"one", target)
        assert selector.select(5.0)
        assert [data for data, _ in server.read()] == [b"one"]
        assert counting.failed == 0  # the kernel said nothing was left: no receive tried
        burst = [bytes([k]) * k for k in range(1, 6)] + [b"", b"after the empty one"]
        for data in burst:
            sender.sendto(data, target)
        time.sleep(0.05)
        got = [data for data, _ in server.read()]
        assert got == burst[:5]  # an empty datagram reads as none queued: it waits ...
        assert selector.select(0)  # ... with the socket still readable, for the next read
        assert [data for data, _ in server.read()] == burst[5:]
        assert not selector.select(0) and server.read() == []
    finally:
        selector.close()
        sender.close()
        server.close()


def test_a_port_in_use_is_a_clear_error():
    taken = UdpTransport(parse("udpin:127.0.0.1:0"))
    try:
        with pytest.raises(TransportError, match="cannot open udpin:127.0.0.1:.*in use"):
            UdpTransport(parse(f"udpin:127.0.0.1:{taken.port}"))
    finally:
        taken.close()


def test_tcp_stream_is_cut_into_whole_frames_and_a_closed_peer_is_an_error():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    sender = Endpoint(1)
    frames = [_frame(sender) for _ in range(3)]
    stream = b"\x00junk" + b"".join(frames)

    def serve():
        conn, _ = listener.accept()
        with conn:
            cuts = [0, 9, 30, len(stream)]
            for start, end in zip(cuts, cuts[1:]):  # frames split across writes
                conn.sendall(stream[start:end])
                time.sleep(0.05)
            reply = conn.recv(1024)
            conn.sendall(reply)  # echo, then close
        listener.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    transport = StreamTransport(parse(f"tcp:127.0.0.1:{port}"))
    try:
        got = _read(transport, 3)
        assert [data for data, _ in got] == frames
        echo = _frame(sender)
        transport.send(echo)
        assert [data for data, _ in _read(transport, 1)] == [echo]
        thread.join(5)
        with pytest.raises(TransportError, match="closed by the other end"):
            for _ in range(100):
                transport.read()
                time.sleep(0.01)
    finally:
        transport.close()


def test_serial_device_through_a_pty():
    master, slave = os.openpty()
    name = os.ttyname(slave)
    transport = StreamTransport(parse(f"{name},115200"))
    try:
        sender = Endpoint(7)
        frame = _frame(sender)
        os.write(master, frame[:5])
        assert transport.read() == []  # half a frame: kept, not dropped
        os.write(master, frame[5:])
        (data, _), = _read(transport, 1)
        assert data == frame
        transport.send(frame)
        time.sleep(0.05)
        assert os.read(master, 1024) == frame
    finally:
        transport.close()
        os.close(master)
        os.close(slave)


def test_a_missing_serial_device_is_a_clear_error():
    with pytest.raises(TransportError, match="cannot open /dev/does-not-exist"):
        StreamTransport(parse("/dev/does-not-exist,57600"))


class _Kept:
    """A service that keeps (link, data, the time it was handed, the time it was handed at)
    for every datagram; ``passive`` links need not wake it; a datagram b"busy" keeps it
    busy for 0.2 s."""

    def __init__(self, passive=frozenset(), tick: float = 0.3) -> None:
        self.got, self.quiet, self.tick = [], frozenset(passive), tick
        self.stopped = False
        self.next_timer = time.monotonic() + tick
        self.timers = 0

    def on_datagram(self, link, data, peer, now):
        self.got.append((link, data, now, time.monotonic()))
        if data == b"busy":
            time.sleep(0.2)
        return []

    def on_timer(self, now):
        if now >= self.next_timer:
            self.next_timer, self.timers = now + self.tick, self.timers + 1
        return []

    def deadline(self):
        return self.next_timer

    def done(self):
        return self.stopped

    def passive(self):
        return self.quiet


def _serving(service, links: list[str], **kw):
    from chaoslink.transport import serve

    transports = {name: UdpTransport(parse("udpin:127.0.0.1:0")) for name in links}
    thread = threading.Thread(target=serve, args=(service, transports),
                              kwargs={"stamps": True, **kw}, daemon=True)
    thread.start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(link: str, data: bytes) -> float:
        sent = time.monotonic()
        sender.sendto(data, ("127.0.0.1", transports[link].port))
        return sent

    def wait_for(count: int) -> None:
        deadline = time.monotonic() + 5.0
        while len(service.got) < count and time.monotonic() < deadline:
            time.sleep(0.005)
        assert len(service.got) >= count

    def stop() -> None:
        service.stopped = True
        send(links[0], b"bye")  # wake it to see it
        thread.join(5.0)
        sender.close()
        for t in transports.values():
            t.close()

    return send, wait_for, stop


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS: Linux")
def test_a_datagram_is_handed_over_at_the_time_it_came_not_when_it_was_read():
    """A service busy for 0.2 s reads what came meanwhile late; it is handed over with
    the kernel's time of arrival (a real-time agent starts its clock on one)."""
    service = _Kept()
    send, wait_for, stop = _serving(service, ["a"])
    try:
        send("a", b"warm")  # (the kernel may stamp the very first datagrams late)
        wait_for(1)
        send("a", b"busy")
        wait_for(2)
        came = send("a", b"late")
        wait_for(3)
        _, data, now, handed = service.got[2]
        assert data == b"late"
        assert handed - came > 0.1  # read once the service was done being busy ...
        assert abs(now - came) < 0.02  # ... at the time it came
    finally:
        stop()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS: Linux")
def test_a_passive_link_never_wakes_the_loop_and_is_read_first_in_the_order_things_came():
    service = _Kept(passive={"quiet"})
    send, wait_for, stop = _serving(service, ["quiet", "loud"])
    try:
        send("loud", b"warm")
        send("quiet", b"warm")
        wait_for(2)
        timers = service.timers
        while service.timers == timers:  # just after a timer's wake-up: 0.3 s to the next
            time.sleep(0.002)
        timers = service.timers
        quiet = send("quiet", b"q")
        time.sleep(0.05)
        loud = send("loud", b"l")
        wait_for(4)
        (l1, d1, now1, handed1), (l2, d2, now2, _) = service.got[2:4]
        assert (l1, d1, l2, d2) == ("quiet", b"q", "loud", b"l")  # the order they came
        assert handed1 >= loud  # the quiet one did not wake the loop: the loud one did
        assert abs(now1 - quiet) < 0.02 and abs(now2 - loud) < 0.02
        due = service.next_timer
        alone = send("quiet", b"alone")  # with nothing loud: read on the timer's wake-up
        wait_for(5)
        _, data, now, handed = service.got[4]
        assert data == b"alone" and abs(now - alone) < 0.02
        assert handed >= due - 0.002 and service.timers > timers
    finally:
        stop()


class _TimerFirst(_Kept):
    """A :class:`_Kept` whose timer goes first on a wake-up by the clock alone (as a
    real-time agent's), each of its timer ticks kept as ("timer", …) among the datagrams."""

    timer_first = True

    def on_timer(self, now):
        if now >= self.next_timer:
            self.got.append(("timer", b"", now, time.monotonic()))
        return super().on_timer(now)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS: Linux")
def test_a_timer_first_service_has_its_timer_before_what_its_passive_links_hold():
    """On a wake-up by the clock alone the timer comes first, then what the passive link
    holds, at the time it came (before the timer's); with a datagram that wakes the loop,
    everything in the order it came, as for any service."""
    service = _TimerFirst(passive={"quiet"})
    send, wait_for, stop = _serving(service, ["quiet", "loud"])
    try:
        send("loud", b"warm")
        wait_for(1)
        ticks = len([g for g in service.got if g[0] == "timer"])
        while len([g for g in service.got if g[0] == "timer"]) == ticks:
            time.sleep(0.002)  # just after a timer's wake-up: 0.3 s to the next
        start = len(service.got)
        sent = send("quiet", b"alone")
        wait_for(start + 2)
        (l1, _, now1, _), (l2, d2, now2, _) = service.got[start:start + 2]
        assert (l1, l2, d2) == ("timer", "quiet", b"alone")
        assert abs(now2 - sent) < 0.02 and now2 < now1
        start = len(service.got)
        quiet = send("quiet", b"q")
        time.sleep(0.02)
        send("loud", b"l")
        wait_for(start + 2)
        assert [(g[0], g[1]) for g in service.got[start:start + 2]] == [
            ("quiet", b"q"), ("loud", b"l")]
        assert abs(service.got[start][2] - quiet) < 0.02
    finally:
        stop()


def test_the_loop_counts_a_wake_up_later_than_it_asked_for_and_one_that_took_long():
    """A late wake-up (here the loop's clock jumps 0.1 s while it waits for its timer: as
    it reads when the process was not run) and a long one (a datagram that keeps the
    service busy 0.2 s), each counted with when and how long; the quick ones not."""
    from chaoslink.transport import Stalls

    stalls, shift = Stalls(threshold=0.05), [0.0]
    service = _Kept()
    send, wait_for, stop = _serving(service, ["a"], stalls=stalls,
                                    clock=lambda: time.monotonic() + shift[0])
    try:
        send("a", b"warm")
        wait_for(1)
        time.sleep(0.05)  # waiting for its timer, up to 0.3 s away
        timers, jumped = service.timers, time.monotonic()
        shift[0] = 0.1
        while service.timers == timers:
            time.sleep(0.005)
        assert stalls.count == {"late": 1, "long": 0}, stalls.figures()
        (began, kind, late), = stalls.kept
        assert kind == "late" and 0.1 <= late < 0.2 and jumped - 0.3 < began < jumped + 0.4
        before = time.monotonic()
        send("a", b"busy")
        wait_for(2)
        time.sleep(0.25)
        assert stalls.count == {"late": 1, "long": 1}, stalls.figures()
        began, kind, spent = stalls.kept[1]
        assert kind == "long" and 0.2 <= spent < 0.3 and before < began - 0.1 < before + 0.1
        figures = stalls.figures()
        assert figures["worst_long_s"] == spent and figures["worst_late_s"] == late
    finally:
        stop()


def test_frames_for_one_link_and_peer_are_bundled_into_datagrams_up_to_the_limit():
    from chaoslink.transport import bundled

    a, b, c = b"a" * 500, b"b" * 500, b"c" * 500
    outgoing = [("chaos", a, None), ("vehicle", b"v1", None), ("chaos", b, None),
                ("chaos", c, None), ("chaos", b"x", ("10.0.0.2", 5)), ("vehicle", b"v2", None),
                ("chaos", b"y" * 2000, None)]
    got = bundled(outgoing, {"chaos": 1400})
    assert got == [("chaos", a + b, None),  # 1000 bytes; the third would make 1500
                   ("vehicle", b"v1", None),  # links not bundling go as they are, in order
                   ("chaos", c, None),
                   ("chaos", b"x", ("10.0.0.2", 5)),  # another peer: its own datagram
                   ("vehicle", b"v2", None),
                   ("chaos", b"y" * 2000, None)]  # larger than the limit: alone
    assert bundled(outgoing, {}) == outgoing


def test_a_bundled_datagram_reaches_the_peer_whole_and_its_frames_decode_each():
    """Real sockets: one send of a service's three frames for the same peer; the
    receiver's endpoint cuts the datagram into its frames."""
    from chaoslink.protocol import chaos_rx
    from chaoslink.transport import BUNDLE, _send

    receiver = UdpTransport(parse("udpin:127.0.0.1:0"))
    sender = UdpTransport(parse(f"udpout:127.0.0.1:{receiver.port}"), bundle=BUNDLE)
    try:
        endpoint = Endpoint(250, 1)
        frames = [endpoint.encode(chaos_rx(i, 1.0, 0.5 + i)) for i in range(3)]
        _send({"chaos": sender}, [("chaos", f, None) for f in frames], {"chaos": BUNDLE})
        deadline = time.monotonic() + 2.0
        got = []
        while not got and time.monotonic() < deadline:
            got = receiver.read()
            time.sleep(0.001)
        assert len(got) == 1 and got[0][0] == b"".join(frames)
        messages = Endpoint(1, 191).receive(got[0][0])
        assert [(m.array_id, m.data[0]) for m in messages] == [(0, 0.5), (1, 1.5), (2, 2.5)]
    finally:
        receiver.close()
        sender.close()


@pytest.mark.parametrize("epoll", [False, *([True] if hasattr(select, "epoll") else [])],
                         ids=["selectors", *(["epoll"] if hasattr(select, "epoll") else [])])
def test_the_loops_poll_names_the_links_ready_and_waits_at_least_its_timeout(monkeypatch,
                                                                             epoll):
    """serve's links by name, epoll where Linux has it and selectors elsewhere: a link
    whose datagram waits is named (and no other), a link taken off is never named, and
    with none ready it waits its whole timeout, not a millisecond less."""
    from chaoslink import transport

    if not epoll:
        monkeypatch.delattr(transport.select, "epoll", raising=False)
    a, b = (UdpTransport(parse("udpin:127.0.0.1:0")) for _ in range(2))
    poll = transport._Poll()
    assert (poll._epoll is not None) == epoll
    try:
        poll.register(a.fileno(), "a")
        poll.register(b.fileno(), "b")
        began = time.monotonic()
        assert poll.select(0.0123) == []
        assert time.monotonic() - began >= 0.0123
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.sendto(b"x", ("127.0.0.1", b.port))
        assert poll.select(1.0) == ["b"]
        poll.unregister(b.fileno())
        assert poll.select(0.0) == []  # b still holds its datagram, but is not polled
        sender.sendto(b"y", ("127.0.0.1", a.port))
        assert poll.select(1.0) == ["a"]
        sender.close()
    finally:
        poll.close()
        a.close()
        b.close()
