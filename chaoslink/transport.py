"""Transports for MAVLink links, from the connection strings users know, and the I/O loop.

    udpin:HOST:PORT      listen; talk to every peer that has sent us a datagram
    udpout:HOST:PORT     send to HOST:PORT; replies come back to our ephemeral port
    tcp:HOST:PORT        connect as a client (a byte stream, split into frames)
    /dev/ttyUSB0[,BAUD]  a serial port (pyserial), a byte stream like TCP

Everything else in chaoslink is sans-I/O: a :class:`Service` turns datagrams and timer
ticks into datagrams to send; :func:`serve` is the one loop that owns the sockets. UDP
sockets are drained on every wake-up (asyncio's default datagram endpoint was measured
losing most packets under load here; a drained non-blocking socket did not).

In real time (``serve(stamps=True)``) every UDP datagram is handed to the service with
the time the kernel received it (Linux SO_TIMESTAMPNS), not the time the process got
round to it: on two cores shared by a swarm's processes the two differ by milliseconds,
and a real-time agent starts its clock on the arrival of r for period 0 — twenty agents
had clocks 17 ms apart, and the emulator waited on the latest every period. Lockstep
needs no wall-clock times and reads as it always did.

In real time a service may also name *passive* links (``Service.passive``): links whose
datagrams never wake the loop, read instead on every wake-up, each still at the time it
came (so only where the kernel stamps them). A real-time plant steps on its clock and
uses the latest setpoints; it no longer wakes for each of twenty setpoints a period.

A UDP link may *bundle* (``UdpTransport.bundle``): the frames a service hands over in
one call for the same peer go out in as few datagrams as fit ``bundle`` bytes each
(:func:`bundled`), as MAVLink over UDP allows (a receiver cuts a datagram into its
frames). The chaos link does, between a process of several agents and the emulator: a
period's samples, and its r's, were a datagram each, and a datagram costs a send, a
receive and a share of a wake-up (about 9 µs of CPU a frame on loopback here, 2 bundled
by 25: ``tools/load.py --limit`` prints both). The vehicle links do not: an autopilot
is not ours to assume it of.
"""

from __future__ import annotations

import array
import ctypes
import gc
import logging
import math
import operator
import os
import select
import selectors
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from .errors import ChaoslinkError

try:  # POSIX: how many bytes wait on a socket
    import fcntl
    import termios
    _FIONREAD: int | None = termios.FIONREAD
except ImportError:  # (Windows)
    _FIONREAD = None

log = logging.getLogger(__name__)
# Linux's SO_TIMESTAMPNS (asm-generic; Python does not name it): a datagram's receive time
SO_TIMESTAMPNS = 35 if sys.platform == "linux" else None
PEER_TIMEOUT = 30.0  # seconds a udpin peer stays a destination without sending
PARENT_ENV = "CHAOSLINK_PARENT_PID"  # a launcher's pid: serve_process dies with it
STALL = 0.005  # s: a loop's wake-up later or longer than this is a stall (Stalls)


class TransportError(ChaoslinkError, OSError):
    """A connection string that cannot be opened (bad syntax, port in use, no device)."""


@dataclass(frozen=True)
class Address:
    kind: str  # "udpin", "udpout", "tcp", "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse(text: str) -> Address:
    """A connection string as an :class:`Address` (see the module docstring)."""
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        device, _, baud = text.partition(",")
        try:
            return Address("serial", device=device, baud=int(baud) if baud else 57600)
        except ValueError:
            raise TransportError(f"bad baud rate in {text!r} (fix: /dev/ttyUSB0,57600)") from None
    kind, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udpin", "udpout", "tcp") or not host or not port.isdigit():
        raise TransportError(f"bad connection string {text!r} (fix: udpin:HOST:PORT, "
                             "udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyUSB0,BAUD)")
    if not 0 <= int(port) <= 65535:
        raise TransportError(f"port out of range in {text!r}")
    return Address(kind, host, int(port))


class Transport(Protocol):
    def fileno(self) -> int: ...
    def read(self) -> list[tuple[bytes, object]]: ...
    def send(self, data: bytes, peer: object | None = None) -> None: ...
    def close(self) -> None: ...


_TIMESPEC = struct.Struct("qq")


@dataclass
class UdpTransport:
    """A UDP socket: ``udpin`` answers its peers, ``udpout`` talks to one address."""

    address: Address
    peers: dict = field(default_factory=dict)
    dropped_sends: int = 0
    bundle: int = 0  # bytes a datagram of bundled frames may hold (0: one frame a datagram)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.setblocking(False)
        self._size = array.array("i", [0])  # FIONREAD's answer
        try:
            if self.address.kind == "udpin":
                if self.address.host in ("0.0.0.0", ""):
                    log.warning("listening on all interfaces (%s): anyone on the network can "
                                "reach this link", self.address)
                self.sock.bind((self.address.host, self.address.port))
                self.target = None
            else:
                self.sock.bind(("127.0.0.1" if self.address.host in ("127.0.0.1", "localhost")
                                else "0.0.0.0", 0))
                self.target = (self.address.host, self.address.port)
        except OSError as exc:
            self.sock.close()
            raise TransportError(f"cannot open {self.address}: {exc.strerror}") from None

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> list[tuple[bytes, object]]:
        """Every datagram queued. It stops when the kernel says none is left (FIONREAD),
        not on a failed receive: on most wake-ups one datagram is queued, and a receive
        that fails costs more than the one that succeeded (an exception, 3 µs here)."""
        out = []
        now = time.monotonic() if self.target is None else None  # (udpin: its peers' time)
        while True:
            try:
                data, peer = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # an ICMP for an earlier send; the peer is not there (yet)
            if now is not None:
                self.peers[peer] = now
            out.append((data, peer))
            if not self._queued():
                return out

    def stamp(self) -> bool:
        """Have the kernel stamp each datagram with the time it came (for
        :meth:`read_stamped`); False where it cannot."""
        if SO_TIMESTAMPNS is None:
            return False
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            return False
        return True

    def read_stamped(self, now: float, clock_offset: float) -> list[tuple[bytes, object, float]]:
        """Every datagram queued, with the time it came on the service's clock: ``now``
        less its age by the kernel's stamp (``clock_offset``: the wall clock less the
        service's, now); one the kernel did not stamp came ``now``."""
        out = []
        while True:
            try:
                data, ancillary, _, peer = self.sock.recvmsg(65536, 64)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue
            at = now
            for level, kind, value in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(value) >= 16:
                    seconds, nanoseconds = _TIMESPEC.unpack_from(value)
                    at = min(now, seconds + nanoseconds * 1e-9 - clock_offset)
            if self.address.kind == "udpin":
                self.peers[peer] = now
            out.append((data, peer, at))
            if not self._queued():
                return out

    def _queued(self) -> bool:
        """A datagram is waiting (Linux: the size of the next one; an empty one reads as
        none here and waits for the next wake-up, as the socket stays readable)."""
        if _FIONREAD is None:
            return True  # no way to ask: receive until one fails
        fcntl.ioctl(self.sock.fileno(), _FIONREAD, self._size)
        return self._size[0] > 0

    def destinations(self) -> list:
        if self.target is not None:
            return [self.target]
        now = time.monotonic()
        for peer, seen in list(self.peers.items()):
            if now - seen > PEER_TIMEOUT:
                del self.peers[peer]
        return list(self.peers)

    def send(self, data: bytes, peer: object | None = None) -> None:
        if peer is None and self.target is not None:  # udpout: its one address
            peer = self.target
        for destination in ([peer] if peer is not None else self.destinations()):
            try:
                self.sock.sendto(data, destination)
            except (BlockingIOError, ConnectionRefusedError, OSError):
                self.dropped_sends += 1

    def close(self) -> None:
        self.sock.close()


@dataclass
class StreamTransport:
    """TCP client or serial port: a byte stream cut into MAVLink frames."""

    address: Address
    buffer: bytes = b""

    def __post_init__(self) -> None:
        if self.address.kind == "tcp":
            try:
                self.sock = socket.create_connection((self.address.host, self.address.port),
                                                     timeout=10)
            except OSError as exc:
                raise TransportError(f"cannot connect to {self.address}: {exc}") from None
            self.sock.setblocking(False)
            self._read = lambda: self.sock.recv(65536)
            self._write = self.sock.sendall
            self._fileno = self.sock.fileno
        else:
            try:
                import serial
            except ImportError:
                raise TransportError("serial links need pyserial (pip install pyserial)") from None
            try:
                self.port = serial.Serial(self.address.device, self.address.baud, timeout=0)
            except serial.SerialException as exc:
                raise TransportError(f"cannot open {self.address}: {exc}") from None
            self._read = lambda: self.port.read(4096)
            self._write = self.port.write
            self._fileno = self.port.fileno

    def fileno(self) -> int:
        return self._fileno()

    def read(self) -> list[tuple[bytes, object]]:
        from .protocol import split_frames

        try:
            chunk = self._read()
        except (BlockingIOError, InterruptedError):
            chunk = None
        except OSError as exc:
            raise TransportError(f"{self.address}: {exc}") from None
        if chunk == b"" and self.address.kind == "tcp":  # readable and empty: the peer left
            raise TransportError(f"{self.address}: connection closed by the other end")
        frames, self.buffer = split_frames(self.buffer + (chunk or b""))
        return [(frame, None) for frame in frames]

    def send(self, data: bytes, peer: object | None = None) -> None:
        self._write(data)

    def close(self) -> None:
        (self.sock if self.address.kind == "tcp" else self.port).close()


def open_transport(text: str | Address) -> Transport:
    address = parse(text) if isinstance(text, str) else text
    if address.kind in ("udpin", "udpout"):
        return UdpTransport(address)
    return StreamTransport(address)


# --------------------------------------------------------------------------- signing


def add_signing_arguments(parser) -> None:
    """``--key FILE`` and ``--require-signing`` on a part's command line."""
    parser.add_argument("--key", metavar="FILE",
                        help="MAVLink 2 signing key (32 bytes, raw or 64 hex digits; "
                             "chaoslink keygen FILE): sign everything sent, drop everything "
                             "received that is not signed with it")
    parser.add_argument("--require-signing", action="store_true",
                        help="refuse to start without --key")


def signing_key(parser, args) -> bytes | None:
    """The key the arguments name (argparse's error, which exits 2, if it is bad or if
    signing is required and none is given)."""
    from .protocol import SigningError, load_key

    if args.key is None:
        if args.require_signing:
            parser.error("signing is required (--require-signing) but no key was given "
                         "(fix: --key FILE; chaoslink keygen FILE makes one)")
        return None
    try:
        return load_key(args.key)
    except SigningError as exc:
        parser.error(str(exc))


# --------------------------------------------------------------------------- the loop

Outgoing = list[tuple[str, bytes, object | None]]  # (link, datagram, peer or None for all)


class Service(Protocol):
    """A sans-I/O participant: datagrams and ticks in, datagrams out."""

    def on_datagram(self, link: str, data: bytes, peer: object, now: float) -> Outgoing: ...
    def on_timer(self, now: float) -> Outgoing: ...
    def deadline(self) -> float: ...
    def done(self) -> bool: ...
    def idle(self) -> None: ...  # optional: called with nothing left to send
    def passive(self) -> frozenset[str]: ...  # optional: links that need not wake it (now)
    # optional, ``timer_first = True``: on a wake-up by the clock alone, its timer before
    # what its passive links hold (:func:`serve`)


class Stalls:
    """A real-time loop's stalls, as it sees them on its own clock: a wake-up ``late``,
    more than ``threshold`` s after it was due (the time it asked to be woken at, or
    when the first datagram that wakes it came, by the kernel's stamp, whichever was
    first, but not before its previous wake-up's work ended): the process was not run,
    the machine or another process had the cores; or ``long``, its work from waking to
    waiting again taking more than that (its own code, or preempted, or blocked in a
    call). A missed deadline beside one names the process that stalled.

    Two clock reads a wake-up. The first ``keep`` of each kind are kept with their
    time (the loop's clock: time.monotonic), every one is counted."""

    def __init__(self, threshold: float = STALL, keep: int = 1000) -> None:
        self.threshold, self.keep = threshold, keep
        self.count = {"late": 0, "long": 0}
        self.worst = {"late": 0.0, "long": 0.0}
        self.kept: list[tuple[float, str, float]] = []  # (when it began, kind, s)

    def note(self, kind: str, began: float, seconds: float) -> None:
        self.count[kind] += 1
        self.worst[kind] = max(self.worst[kind], seconds)
        if self.count[kind] <= self.keep:
            self.kept.append((round(began, 6), kind, round(seconds, 6)))

    def figures(self) -> dict:
        return {"threshold_s": self.threshold, "late": self.count["late"],
                "long": self.count["long"], "worst_late_s": round(self.worst["late"], 6),
                "worst_long_s": round(self.worst["long"], 6), "kept": self.kept}


class _Poll:
    """The links that wake :func:`serve`'s loop: ``select`` gives the names of those
    ready. epoll itself where there is one: ``selectors``' select builds a key object
    and a tuple for each ready link in Python, 182 of a lockstep agent's 4527 opcodes
    a period in a ring of 20, 71 this way (counted in the live processes,
    docs/PERFORMANCE.md). Elsewhere ``selectors``."""

    def __init__(self) -> None:
        self.names: dict[int, str] = {}
        self._epoll = select.epoll() if hasattr(select, "epoll") else None
        self._other = None if self._epoll is not None else selectors.DefaultSelector()

    def register(self, fd: int, name: str) -> None:
        self.names[fd] = name
        if self._epoll is not None:
            self._epoll.register(fd, select.EPOLLIN)
        else:
            self._other.register(fd, selectors.EVENT_READ, name)

    def unregister(self, fd: int) -> None:
        del self.names[fd]
        if self._epoll is not None:
            self._epoll.unregister(fd)
        else:
            self._other.unregister(fd)

    def select(self, timeout: float) -> list[str]:
        """The names of the links ready within ``timeout`` s (at least that long, as
        ``selectors`` waits: epoll counts whole milliseconds)."""
        if self._epoll is None:
            return [key.data for key, _ in self._other.select(timeout)]
        names = self.names
        return [names[fd] for fd, _ in self._epoll.poll(math.ceil(timeout * 1e3) * 1e-3
                                                         if timeout > 0 else 0)]

    def close(self) -> None:
        if self._epoll is not None:
            self._epoll.close()
        else:
            self._other.close()


def serve(service: Service, transports: dict[str, Transport], *,
          clock: Callable[[], float] = time.monotonic,
          stop: Callable[[], bool] = lambda: False, stamps: bool = False,
          stalls: Stalls | None = None) -> None:
    """Run ``service`` on ``transports`` until it is done or ``stop()`` says so.

    ``stamps`` (real time): each datagram is handed over at the time it came where the
    kernel can say (UDP on Linux), else at the time it was read; those read on one
    wake-up in the order they came. A datagram that came while the service was busy is
    so handed a time before the one its last timer call was: the time of each event,
    not of its handling. Without it (lockstep: the clock is the swarm's, not the wall's)
    each datagram is handed over as it is read, and no link is passive. ``stalls``
    counts the loop's late and long wake-ups (:class:`Stalls`).

    A service whose ``timer_first`` is true has its timer called first on a wake-up by
    the clock alone (no link that wakes it ready), and what its passive links hold
    handed over after: a real-time agent's sample of t_k goes out before the telemetry
    that came meanwhile is decoded (the agent takes a fix that came before t_k as
    the period's, handed over later or not)."""
    waking = _Poll()  # the links that wake the loop
    quiet = _Poll()   # passive ones, read on every wake-up
    for name, transport in transports.items():
        waking.register(transport.fileno(), name)
    stamped = {name for name, t in transports.items()
               if stamps and hasattr(t, "stamp") and t.stamp()}
    idle = getattr(service, "idle", None)
    limits = _limits(transports)
    passive_now = getattr(service, "passive", None) if stamped else None
    passive: frozenset[str] = frozenset()
    timer_first = bool(getattr(service, "timer_first", False))
    try:
        while not service.done() and not stop():
            if passive_now is not None:
                wanted = frozenset(passive_now()) & stamped
                if wanted != passive:
                    _move(transports, waking, quiet, passive - wanted, wanted - passive)
                    passive = wanted
            asked = clock()
            wait = max(0.0, min(service.deadline() - asked, 0.5))
            ready = waking.select(wait)
            woke = clock()
            due = asked + wait  # when the loop should have woken: its timer, or ...
            if not ready and woke - due > STALL:
                # woken late with nothing ready: a select interrupted (a stopped process
                # continued) returns nothing once its timeout is past (PEP 475), whatever
                # came meanwhile; read that now, not on the next wake-up
                ready = waking.select(0)
            after = None  # passive links' datagrams handed over after the timer
            if passive:
                if timer_first and not ready:
                    after = quiet.select(0)
                else:
                    ready += quiet.select(0)
            if ready and stamped:
                came = _hand_over(service, transports, ready, stamped, woke, passive, limits)
                due = max(asked, min(due, came))  # ... a datagram that wakes it came
            else:
                for link in ready:
                    for data, peer in transports[link].read():
                        _send(transports, service.on_datagram(link, data, peer, clock()),
                              limits)
            if stalls is not None and woke - due > stalls.threshold:
                stalls.note("late", due, woke - due)
            _send(transports, service.on_timer(clock()), limits)
            if after:
                _hand_over(service, transports, after, stamped, woke, passive, limits)
            if idle is not None:
                idle()
            if stalls is not None and (spent := clock() - woke) > stalls.threshold:
                stalls.note("long", woke, spent)
    finally:
        waking.close()
        quiet.close()


def _move(transports, waking, quiet, back: frozenset, away: frozenset) -> None:
    """Links ``back`` wake the loop again, links ``away`` no longer do."""
    for name in back:
        quiet.unregister(transports[name].fileno())
        waking.register(transports[name].fileno(), name)
    for name in away:
        waking.unregister(transports[name].fileno())
        quiet.register(transports[name].fileno(), name)


def _hand_over(service, transports, ready, stamped, now: float,
               passive: frozenset[str] = frozenset(), limits: dict | None = None) -> float:
    """Every datagram waiting on the ``ready`` links, to the service in the order they
    came. Returns when the first of them on a link that wakes the loop (not
    ``passive``) came (``now`` if none says)."""
    offset = time.time() - now  # the wall clock's lead on the service's, for the stamps
    came = []
    for link in ready:
        transport = transports[link]
        if link in stamped:
            came.extend((at, link, data, peer)
                        for data, peer, at in transport.read_stamped(now, offset))
        else:
            came.extend((now, link, data, peer) for data, peer in transport.read())
    if len(came) > 1:
        came.sort(key=operator.itemgetter(0))
    for at, link, data, peer in came:
        _send(transports, service.on_datagram(link, data, peer, at), limits)
    return next((at for at, link, _, _ in came if link not in passive), now)


def serve_process(service: Service, transports: dict[str, Transport], *,
                  on_wake: Callable[[], None] | None = None, batch: bool = False,
                  stamps: bool = False, stalls: Stalls | None = None) -> None:
    """:func:`serve` as a process's main loop: SIGTERM and SIGINT end it cleanly (the
    caller's ``finally`` closes its files), and the set-up's objects are frozen out of
    the garbage collector's way, so no long collection pauses a run. ``on_wake`` runs
    on every wake-up (progress reports); ``stamps`` and ``stalls``: :func:`serve`'s.

    ``batch``: the scheduler's batch policy (Linux SCHED_BATCH) for a process that need
    not preempt the one that woke it (an agent): woken by a datagram, it waits for the
    sender to block instead of preempting it, so the plant and the emulator send all of a
    period's datagrams before the agents run. In real time that matters twice: the
    agents' clocks start on r_0's arrival, and an emulator preempted after each of its
    twenty r_0's gave them clocks up to 9.5 ms apart (0.2–1.8 ms with the policy). Where
    the policy does not exist nothing changes."""
    if batch:
        _batch_policy()
    stopping: list[bool] = []
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopping.append(True))
    if not _die_with_parent():
        stopping.append(True)  # the launcher is already gone
    gc.collect()
    gc.freeze()

    def stop() -> bool:
        if on_wake is not None:
            on_wake()
        return bool(stopping)

    serve(service, transports, stop=stop, stamps=stamps, stalls=stalls)


def _batch_policy() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError) as exc:  # not Linux, or refused: the default policy
        log.debug("no batch scheduling policy: %s", exc)


def _die_with_parent() -> bool:
    """With ``CHAOSLINK_PARENT_PID`` set, have the kernel send us SIGTERM when that process
    dies (PR_SET_PDEATHSIG); False if it is already gone. Set here, after exec, not in a
    ``preexec_fn``: a fork of a launcher with threads (Rerun's) can hang before exec."""
    expected = os.environ.get(PARENT_ENV)
    if not expected:
        return True
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the launcher's own shutdown must do
        return True
    return os.getppid() == int(expected)


BUNDLE = 1400  # bytes: a bundle fits an Ethernet frame, so no IP fragments on a network


def bundled(outgoing: Outgoing, limits: dict[str, int]) -> Outgoing:
    """``outgoing`` with the frames for one link and peer joined into datagrams of at most
    ``limits[link]`` bytes, each where its first frame was; links not in ``limits``, and
    a frame larger than its limit, go as they are. Order is kept within each link."""
    out: list = []
    open_at: dict[tuple, int] = {}  # (link, peer) → the index of its bundle being filled
    for link, data, peer in outgoing:
        limit = limits.get(link, 0)
        if limit:
            at = open_at.get((link, peer))
            if at is not None and len(out[at][1]) + len(data) <= limit:
                out[at] = (link, out[at][1] + data, peer)
                continue
            open_at[(link, peer)] = len(out)
        out.append((link, data, peer))
    return out


def _limits(transports: dict[str, Transport]) -> dict[str, int]:
    return {name: t.bundle for name, t in transports.items() if getattr(t, "bundle", 0)}


def _send(transports: dict[str, Transport], outgoing: Outgoing,
          limits: dict[str, int] | None = None) -> None:
    if limits and len(outgoing) > 1:
        outgoing = bundled(outgoing, limits)
    for link, data, peer in outgoing:
        transports[link].send(data, peer)
