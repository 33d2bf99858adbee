"""Autopilot adapters: how to ask PX4 or ArduPilot to follow offboard setpoints.

Each adapter is a table: the autopilot id HEARTBEAT carries, how custom_mode encodes
the mode that follows setpoints (ArduPilot GUIDED, PX4 OFFBOARD) and the hold mode a
failsafe uses, and whether setpoints must already stream before that mode is accepted
(PX4: > 2 Hz for > 1 s). The agent picks one from the vehicle's HEARTBEAT; the SITL
plant's personalities implement the same tables from the vehicle side.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED

# SET_POSITION_TARGET_LOCAL_NED type masks (a set bit means "ignore this field")
IGNORE_POSITION = 0b000000000111
IGNORE_VELOCITY = 0b000000111000
IGNORE_ACCEL = 0b000111000000
IGNORE_YAW = 0b010000000000
IGNORE_YAW_RATE = 0b100000000000
ACCEL_ONLY = IGNORE_POSITION | IGNORE_VELOCITY | IGNORE_YAW | IGNORE_YAW_RATE
POSITION_VELOCITY = IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE
VELOCITY_ONLY = IGNORE_POSITION | IGNORE_ACCEL | IGNORE_YAW | IGNORE_YAW_RATE


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Adapter:
    """One autopilot's conventions for offboard control."""

    name: str
    autopilot: int
    follow_mode: int          # custom_mode of GUIDED / OFFBOARD
    hold_mode: int            # custom_mode the failsafe switches to
    prestream: float = 0.0    # seconds of setpoints required before follow_mode
    setpoint_timeout: float = 3.0  # seconds without a setpoint before the vehicle holds

    def set_mode(self) -> tuple[float, float, float]:
        """COMMAND_LONG MAV_CMD_DO_SET_MODE params 1-3 for the follow mode."""
        if self.name == "px4":
            return float(CUSTOM), float((self.follow_mode >> 16) & 0xFF), \
                float((self.follow_mode >> 24) & 0xFF)
        return float(CUSTOM), float(self.follow_mode), 0.0

    def mode_from_command(self, p1: float, p2: float, p3: float) -> int | None:
        """custom_mode requested by a DO_SET_MODE command (None if not a custom mode)."""
        if not int(p1) & CUSTOM:
            return None
        if self.name == "px4":
            return px4_mode(int(p2), int(p3))
        return int(p2)

    def following(self, heartbeat) -> bool:
        return bool(heartbeat.base_mode & ARMED) and heartbeat.custom_mode == self.follow_mode


PX4 = Adapter("px4", mavlink.MAV_AUTOPILOT_PX4, follow_mode=px4_mode(6),
              hold_mode=px4_mode(4, 3), prestream=1.0, setpoint_timeout=0.5)
ARDUPILOT = Adapter("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, follow_mode=4,
                    hold_mode=5, setpoint_timeout=3.0)
ADAPTERS = {"px4": PX4, "ardupilot": ARDUPILOT}


def adapter_for(heartbeat) -> Adapter:
    """The adapter matching a vehicle's HEARTBEAT (PX4 unless it says ArduPilot)."""
    return ARDUPILOT if heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else PX4
