"""An in-memory datagram bus: the swarm's sans-I/O services wired together in one process.

Every service link is a named port; a datagram sent to no particular peer goes to
every port that has sent to that link (as a ``udpin`` socket answers its peers) or to
the link's fixed target (as ``udpout`` does). The clock is virtual: timers fire at the
services' deadlines, so a run takes no wall time beyond the work itself.
"""

from __future__ import annotations

import collections

from chaoslink.transport import BUNDLE, bundled


class Bus:
    def __init__(self) -> None:
        self.services: dict[str, object] = {}
        self.targets: dict[tuple[str, str], tuple[str, str]] = {}
        self.peers: dict[tuple[str, str], set] = collections.defaultdict(set)
        self.queue: collections.deque = collections.deque()
        self.now = 0.0
        self.delivered = 0
        self.tap = None  # callable(src, dst, data) to drop (return False) or watch datagrams
        # the links that bundle, as the services' own mains open them: the chaos link at
        # both ends (chaoslink.transport.bundled)
        self.limits = {"agents": BUNDLE, "medium": BUNDLE}

    def add(self, name: str, service: object) -> None:
        self.services[name] = service

    def swarm(self, plant, medium, agents) -> None:
        """A swarm's services and links as the launcher wires them over UDP: agent i to
        vehicle i and to the medium, the medium to every vehicle."""
        self.add("plant", plant)
        self.add("medium", medium)
        for i, agent in enumerate(agents):
            self.add(f"agent{i}", agent)
            self.connect((f"agent{i}", "vehicle"), ("plant", f"vehicle-{i}"))
            self.connect((f"agent{i}", "medium"), ("medium", "agents"))
            self.connect(("medium", f"vehicle-{i}"), ("plant", f"vehicle-{i}"))

    def connect(self, src: tuple[str, str], dst: tuple[str, str]) -> None:
        """``src`` (service, link) sends to ``dst`` like a ``udpout`` link."""
        self.targets[src] = dst

    def _emit(self, name: str, outgoing) -> None:
        if len(outgoing) > 1:
            outgoing = bundled(outgoing, self.limits)
        for link, data, peer in outgoing:
            src = (name, link)
            if peer is not None:
                destinations = [peer]
            elif src in self.targets:
                destinations = [self.targets[src]]
            else:
                destinations = sorted(self.peers[src])
            for dst in destinations:
                if self.tap is None or self.tap(src, dst, data) is not False:
                    self.queue.append((src, dst, data))

    def run(self, until, *, max_time: float = 1e4, step: float = 0.05) -> None:
        """Deliver datagrams and fire timers until ``until()`` or ``max_time`` (virtual s)."""
        while not until() and self.now < max_time:
            while self.queue:
                src, dst, data = self.queue.popleft()
                self.peers[dst].add(src)
                service = self.services[dst[0]]
                self.delivered += 1
                self._emit(dst[0], service.on_datagram(dst[1], data, src, self.now))
                if until():
                    return
            deadline = min(s.deadline() for s in self.services.values())
            self.now = max(self.now + 1e-6, min(deadline, self.now + step))
            for name, service in self.services.items():
                self._emit(name, service.on_timer(self.now))
