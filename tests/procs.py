"""Finding and following a swarm's real processes (Linux /proc), for the tests that
start them and for the tools that measure them (tools/soak.py, tools/restarts.py)."""

from __future__ import annotations

from pathlib import Path

from sitl.spawn import argv_of


def children(pid: int) -> list[int]:
    """The processes whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def part_name(pid: int) -> str | None:
    """Which part of a swarm a process is, by its command line: ``plant``, ``medium``,
    ``agent 3``, ``agent 4-7`` (a process of several agents); None for anything else, or
    a process that is gone."""
    try:
        argv = argv_of(Path(f"/proc/{pid}/cmdline").read_bytes())
    except OSError:
        return None
    if "-m" not in argv:
        return None
    module = argv[argv.index("-m") + 1]
    if module in ("sitl.plant", "sitl.medium"):
        return module.removeprefix("sitl.")
    ids = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--id"]
    return f"agent {'-'.join(ids[:1] + ids[1:][-1:])}" if ids else None


def pids(marker: str, *words: str) -> list[int]:
    """The processes whose command line holds ``marker`` and every one of ``words``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                argv = argv_of((entry / "cmdline").read_bytes())
            except OSError:
                continue
            if any(marker in a for a in argv) and all(w in argv for w in words):
                found.append(int(entry.name))
    return found


def flown(tlog: Path) -> float:
    """Simulation time a vehicle has flown so far, from its telemetry in the tlog (which
    its agent writes as it goes): the span of LOCAL_POSITION_NED's time_boot_ms."""
    from pymavlink import mavutil

    if not tlog.exists():
        return 0.0
    log = mavutil.mavlink_connection(str(tlog))
    stamps = []
    while (m := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        stamps.append(m.time_boot_ms)
    log.close()
    return (max(stamps) - min(stamps)) / 1e3 if stamps else 0.0


def udp_ports(pid: int) -> list[int]:
    """The local ports of the IPv4 UDP sockets process ``pid`` holds (its fds' socket
    inodes looked up in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().name
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            ports.append(int(fields[1].split(":")[1], 16))
    return sorted(ports)
