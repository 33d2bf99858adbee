"""Bad input at every port of a running swarm: nothing crashes, nothing goes NaN, every bad
datagram is counted, and the run is the clean one bit for bit.

    python tools/fuzz.py [--datagrams 1000000] [--seed 1] [--duration 5]

A lockstep five-robots swarm runs in memory (plant, channel emulator, five agents on the
tests' bus, ``tests/bus.py``). After every legitimate delivery, a batch of bad datagrams
goes to the service that got it, on its ports, from a stranger's address, until each of
the three — the plant's vehicle ports, the emulator's ports, the agents' ports — has had
``--datagrams``. The kinds (``KINDS``): random bytes, valid frames cut short, oversized
datagrams, bad CRC, unknown message ids, MAVLink 1 frames, and valid frames carrying NaN,
inf or ±1e38 in the fields each service uses (chaos samples and replies,
positions, setpoints, command parameters), sent as fast as the services take them.

It checks, and prints per service and kind: no exception; every bad datagram moved at
least one of the service's counters (drops by reason, MAVLink 1 frames, bad values); no
NaN or inf in any state afterwards; and the run equals the in-process sampled run
(``chaoslink simulate``) bit for bit. Exit status 1 if any check fails.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import struct
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "tools")]

from bus import Bus
from pymavlink.dialects.v20 import common as mavlink
from report import REPORT, write_section

from chaoslink.agent import Agent
from chaoslink.protocol import FLOATS, ChaosArray, Endpoint
from chaoslink.runs import load_scenario
from chaoslink.simulate import simulate
from sitl.medium import Medium
from sitl.plant import Plant

KINDS = ("random", "truncated", "oversized", "bad_crc", "unknown_id", "mavlink1", "bad_values")
BAD = (math.nan, math.inf, -math.inf, 1e38, -1e38)
STRANGER = ("fuzzer", "udp")  # the address the bad datagrams come from


class Fuzzer:
    """Bad datagrams for one service's links (see the module docstring)."""

    def __init__(self, seed: int, count: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.count = count
        self.stranger = Endpoint(77, 1)  # a stranger's MAVLink identity

    def datagram(self, service: str, link: str, target: int) -> tuple[str, bytes]:
        kind = KINDS[int(self.rng.integers(len(KINDS)))]
        return kind, getattr(self, kind)(service, link, target)

    def _bytes(self, size: int) -> bytes:
        return self.rng.integers(0, 256, size, dtype=np.uint8).tobytes()

    def _valid(self, service: str, link: str, target: int) -> bytes:
        return self._as(target, self._bad_message(service, link, target, finite=True))

    def _as(self, sysid: int, message) -> bytes:
        """``message`` as a frame from ``sysid`` (the vehicle's own id where it matters:
        a bad value from a stranger would be dropped for being a stranger)."""
        endpoint = Endpoint(sysid, 1)
        endpoint.sequence = int(self.rng.integers(256))
        return endpoint.encode(message)

    def random(self, *_):
        data = bytearray(self._bytes(int(self.rng.integers(1, 300))))
        if self.rng.random() < 0.5:
            data[0] = 0xFD  # looks like a frame, is not one
        return bytes(data)

    def truncated(self, service, link, target):
        frame = self._valid(service, link, target)
        return frame[:int(self.rng.integers(1, len(frame)))]

    def oversized(self, *_):
        return b"\xfd" + self._bytes(int(self.rng.integers(2049, 4096)))

    def bad_crc(self, service, link, target):
        frame = bytearray(self._valid(service, link, target))
        frame[-1 - int(self.rng.integers(2))] ^= 1 + int(self.rng.integers(255))
        return bytes(frame)

    def unknown_id(self, *_):
        payload = self._bytes(int(self.rng.integers(1, 40)))
        msg_id = int(self.rng.integers(60000, 2**24))
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 77, 1,
                             msg_id & 0xFFFF, msg_id >> 16)
        return header + payload + self._bytes(2)

    def mavlink1(self, service, link, target):
        message = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
        frame = bytearray(message.pack(mavlink.MAVLink(None, 77, 1), force_mavlink1=True))
        if self.rng.random() < 0.5:
            frame[-1] ^= 0x5A  # and a bad CRC, half the time
        return bytes(frame)

    def bad_values(self, service, link, target):
        return self._as(target if service != "medium" or link != "agents" else 77,
                        self._bad_message(service, link, target, finite=False))

    def _value(self, finite: bool) -> float:
        return float(self.rng.normal(0, 10)) if finite else BAD[int(self.rng.integers(len(BAD)))]

    def _bad_message(self, service: str, link: str, target: int, finite: bool):
        """A message the service reads, with a value that makes no sense somewhere."""
        v = self._value
        if service == "medium" and link == "agents":  # a chaos sample: H, σ
            data = [0.0] * FLOATS
            data[0], data[1] = (v(finite), 1.0) if self.rng.random() < 0.5 else (1.0, v(finite))
            return ChaosArray(int(self.rng.integers(0, 10**7)), b"CL_TX",
                              int(self.rng.integers(5)), data)
        if service == "agent" and link == "medium":  # r and the relayed σ, bearings
            data = [0.0] * FLOATS
            data[int(self.rng.integers(11))] = v(finite)
            return ChaosArray(int(self.rng.integers(0, 10**7)), b"CL_RX", target - 1, data)
        if service == "plant":
            if self.rng.random() < 0.5:  # a setpoint with a bad number in it
                fields = [0.0] * 9
                fields[int(self.rng.integers(9))] = v(finite)
                return mavlink.MAVLink_set_position_target_local_ned_message(
                    int(self.rng.integers(0, 10**6)), target, 1, mavlink.MAV_FRAME_LOCAL_NED,
                    0, *fields, 0.0, 0.0)
            command = [mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
                       mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE][
                int(self.rng.integers(4))]
            params = [v(finite) if k == 0 else 0.0 for k in range(7)]
            if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and finite:
                params[0] = 0.5  # neither arm nor disarm
            return mavlink.MAVLink_command_long_message(target, 1, command, 0, *params)
        if service == "agent" and self.rng.random() < 0.5:  # a vehicle's report (the emulator
            # reads only GLOBAL_POSITION_INT)
            fields = [v(True) for _ in range(6)]
            fields[int(self.rng.integers(6))] = v(finite)
            return mavlink.MAVLink_local_position_ned_message(
                int(self.rng.integers(0, 10**6)), *fields)
        lat = int(self.rng.integers(900_000_001, 2**31 - 1)) * (1 if self.rng.random() < .5 else -1)
        return mavlink.MAVLink_global_position_int_message(
            int(self.rng.integers(0, 10**6)), lat, int(self.rng.integers(-2**31, 2**31 - 1)),
            0, 0, 0, 0, 0, 0)


class Sink:
    """The stranger's end: what the services answer it (acks, streams) goes nowhere."""

    received = 0

    def on_datagram(self, link, data, peer, now):
        self.received += 1
        return []

    def on_timer(self, now):
        return []

    def deadline(self) -> float:
        return math.inf

    def done(self) -> bool:
        return True


def kind_of(name: str) -> str:
    return "agent" if name.startswith("agent") else name


def _wire(scenario, bus: Bus):
    plant, medium = Plant(scenario, clock_start=0.0), Medium(scenario)
    agents = [Agent(scenario, i) for i in range(scenario.n_agents)]
    bus.swarm(plant, medium, agents)
    bus.add(STRANGER[0], Sink())
    return plant, medium, agents


def legitimate_deliveries(scenario) -> collections.Counter:
    """How many datagrams each service kind gets in the clean run (a dry run first)."""
    bus, seen = Bus(), collections.Counter()
    _, medium, agents = _wire(scenario, bus)
    bus.tap = lambda src, dst, data: seen.update([kind_of(dst[0])]) is None
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=1e5)
    return seen


def counted(service) -> int:
    """Everything a service counts about what it was sent and did not use."""
    endpoints = []
    if isinstance(service, Plant):
        endpoints = [v.endpoint for v in service.vehicles]
        extra = service.arming_refused
    elif isinstance(service, Medium):
        endpoints = [service.agents_endpoint, *service.vehicle_endpoints]
        extra = sum(s.bad_values + s.uplink_duplicates for s in service.stats)
    else:
        endpoints = [service.vehicle_link, service.medium_link]
        extra = 0
    return extra + sum(sum(e.drops.values()) + e.mavlink1 for e in endpoints)


def finite_state(plant: Plant, medium: Medium, agents: list[Agent]) -> bool:
    arrays = [plant.p, plant.v, medium.held_r, medium.held_h]
    for agent in agents:
        arrays += [agent.x, agent.m, agent.n, np.array(agent.samples.sigma)]
    return all(np.all(np.isfinite(a)) for a in arrays)


def run(datagrams: int, seed: int, duration: float) -> dict:
    scenario = load_scenario("five-robots", {"duration": duration, "coupling": "sampled",
                                             "exchange_period": 0.05, "record_interval": 0.5})
    bus = Bus()
    plant, medium, agents = _wire(scenario, bus)
    fuzzer = Fuzzer(seed, datagrams)
    sent = collections.Counter()      # (service kind, datagram kind) → sent
    uncounted = collections.Counter()  # the same, when no counter moved
    errors: list[str] = []
    # bad datagrams after each legitimate one, per service kind: spread over the whole run
    per_delivery = {kind: max(1, math.ceil(datagrams / n)) for kind, n in
                    legitimate_deliveries(scenario).items()}

    def links_of(name: str, service) -> list[tuple[str, int]]:
        if name == "plant":
            return [(f"vehicle-{v.index}", v.index + 1) for v in service.vehicles]
        if name == "medium":
            return [("agents", 1)] + [(f"vehicle-{i}", i + 1) for i in range(medium.count)]
        return [("vehicle", service.sysid), ("medium", service.sysid)]

    original = bus._emit

    def emit(name, outgoing):  # after every legitimate delivery: the bad ones
        original(name, outgoing)
        if name == STRANGER[0]:
            return
        kind = kind_of(name)
        if sum(n for (k, _), n in sent.items() if k == kind) >= datagrams:
            return
        service = bus.services[name]
        links = links_of(name, service)
        for _ in range(per_delivery[kind]):
            link, target = links[int(fuzzer.rng.integers(len(links)))]
            what, data = fuzzer.datagram(kind, link.split("-")[0], target)
            before = counted(service)
            try:
                out = service.on_datagram(link, data, STRANGER, bus.now)
            except Exception as exc:
                errors.append(f"{name} {link} {what}: {type(exc).__name__}: {exc} "
                              f"({data[:24].hex()}…)")
                continue
            sent[(kind, what)] += 1
            if counted(service) == before:
                uncounted[(kind, what)] += 1
            original(name, [o for o in out if o[2] != STRANGER])

    bus._emit = emit
    started = time.perf_counter()
    bus.run(lambda: all(a.done() for a in agents) and medium.finished, max_time=1e5)
    wall = time.perf_counter() - started
    trace = simulate(scenario)
    x = np.array([a.samples.x for a in agents]).transpose(1, 0, 2)
    same = x.shape == trace.x.shape and np.array_equal(x, trace.x)
    return {"sent": sent, "uncounted": uncounted, "errors": errors, "wall": wall,
            "finished": medium.finished and all(a.done() for a in agents),
            "finite": finite_state(plant, medium, agents), "same_as_simulate": same,
            "drops": {"plant": _drops(v.endpoint for v in plant.vehicles),
                      "medium": _drops([medium.agents_endpoint, *medium.vehicle_endpoints]),
                      "agent": _drops(e for a in agents for e in (a.vehicle_link,
                                                                  a.medium_link))}}


def _drops(endpoints) -> dict:
    total = collections.Counter()
    for endpoint in endpoints:
        total.update(endpoint.drops)
        total["mavlink1 (decoded, counted)"] += endpoint.mavlink1
    return dict(total)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datagrams", type=int, default=1_000_000,
                        help="bad datagrams to each of plant, emulator and agents")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--duration", type=float, default=5.0,
                        help="simulation time of the legitimate run")
    parser.add_argument("--report", type=Path, nargs="?", const=REPORT,
                        help="also write the tables into this report (default "
                             "docs/RELIABILITY.md)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the services say what they refuse: 1M times
    result = run(args.datagrams, args.seed, args.duration)
    sent, uncounted = result["sent"], result["uncounted"]
    lines = [f"five-robots lockstep in memory, {args.duration:g} time units, seed {args.seed}: "
             f"{sum(sent.values()):,} bad datagrams in {result['wall']:.1f} s", "",
             "| service | " + " | ".join(KINDS) + " | total | uncounted |",
             "|---" * (len(KINDS) + 3) + "|"]
    for service in ("plant", "medium", "agent"):
        row = [sent[(service, k)] for k in KINDS]
        lost = sum(uncounted[(service, k)] for k in KINDS)
        lines.append(f"| {service} | " + " | ".join(f"{n:,}" for n in row)
                     + f" | {sum(row):,} | {lost:,} |")
    lines.append("")
    for service, drops in result["drops"].items():
        lines.append(f"- {service} counted: " + ", ".join(f"{k} {v:,}" for k, v in
                                                        sorted(drops.items())))
    print("\n".join(lines))
    checks = {"no exception": not result["errors"], "every bad datagram counted":
              not sum(uncounted.values()), "no NaN or inf in any state": result["finite"],
              "run finished": result["finished"],
              "run equals chaoslink simulate bit for bit": result["same_as_simulate"],
              "enough datagrams": all(sum(sent[(s, k)] for k in KINDS) >= args.datagrams
                                      for s in ("plant", "medium", "agent"))}
    verdicts = [f"{'ok  ' if ok else 'FAIL'} {name}" for name, ok in checks.items()]
    print("\n".join(verdicts))
    if args.report is not None:
        write_section(args.report, "fuzz", "\n".join([
            "<!-- fuzz: generated by tools/fuzz.py --report; do not edit by hand -->",
            f"Command: `python tools/fuzz.py --datagrams {args.datagrams} --report`", "",
            *lines, "", *(f"- {v}" for v in verdicts)]))
    for line in result["errors"][:10]:
        print(f"  {line}")
    for (service, kind), n in sorted(uncounted.items()):
        print(f"  uncounted: {service} {kind}: {n}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
