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
    takeoff_in_follow_mode: bool = True  # ArduCopter: NAV_TAKEOFF in GUIDED; PX4: before
    takeoff_amsl: bool = False  # NAV_TAKEOFF param7: PX4 above mean sea level, ArduPilot
    #                             above home

    @property
    def px4(self) -> bool:
        return self.autopilot == mavlink.MAV_AUTOPILOT_PX4

    def set_mode(self, mode: int | None = None) -> tuple[float, float, float]:
        """COMMAND_LONG MAV_CMD_DO_SET_MODE params 1-3 for ``mode`` (the follow mode)."""
        mode = self.follow_mode if mode is None else mode
        if self.px4:
            return float(CUSTOM), float((mode >> 16) & 0xFF), float((mode >> 24) & 0xFF)
        return float(CUSTOM), float(mode), 0.0

    def mode_from_command(self, p1: float, p2: float, p3: float) -> int | None:
        """custom_mode requested by a DO_SET_MODE command (None if not a custom mode)."""
        if not int(p1) & CUSTOM:
            return None
        if self.px4:
            return px4_mode(int(p2), int(p3))
        return int(p2)

    def following(self, heartbeat) -> bool:
        return bool(heartbeat.base_mode & ARMED) and heartbeat.custom_mode == self.follow_mode


PX4 = Adapter("px4", mavlink.MAV_AUTOPILOT_PX4, follow_mode=px4_mode(6),
              hold_mode=px4_mode(4, 3), prestream=1.0, setpoint_timeout=0.5,
              takeoff_in_follow_mode=False, takeoff_amsl=True)
# ArduPilot numbers its modes per vehicle: GUIDED is 4 on Copter, 15 on Rover and Plane;
# the hold is LOITER (Copter 5, Plane 12) or HOLD (Rover 4)
ARDUPILOT = Adapter("ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, follow_mode=4,
                    hold_mode=5, setpoint_timeout=3.0)
ARDUPILOT_ROVER = Adapter("ardupilot-rover", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                          follow_mode=15, hold_mode=4, setpoint_timeout=3.0)
ARDUPILOT_PLANE = Adapter("ardupilot-plane", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                          follow_mode=15, hold_mode=12, setpoint_timeout=3.0)
ADAPTERS = {a.name: a for a in (PX4, ARDUPILOT, ARDUPILOT_ROVER, ARDUPILOT_PLANE)}

ROVER_TYPES = {mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_TYPE_SURFACE_BOAT}
PLANE_TYPES = {mavlink.MAV_TYPE_FIXED_WING}
# vehicles that hover, and so take off (MAV_CMD_NAV_TAKEOFF) before they follow setpoints
HOVERING_TYPES = {mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_TYPE_HEXAROTOR,
                  mavlink.MAV_TYPE_OCTOROTOR, mavlink.MAV_TYPE_TRICOPTER,
                  mavlink.MAV_TYPE_COAXIAL, mavlink.MAV_TYPE_HELICOPTER,
                  mavlink.MAV_TYPE_DECAROTOR, mavlink.MAV_TYPE_DODECAROTOR}
# what a SITL vehicle reports as HEARTBEAT.type
FRAMES = {"copter": mavlink.MAV_TYPE_QUADROTOR, "rover": mavlink.MAV_TYPE_GROUND_ROVER}


def adapter_for(heartbeat) -> Adapter:
    """The adapter matching a vehicle's HEARTBEAT: PX4 unless it says ArduPilot, and for
    ArduPilot the firmware its vehicle type runs (Rover and Plane number GUIDED 15)."""
    if heartbeat.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return PX4
    if heartbeat.type in ROVER_TYPES:
        return ARDUPILOT_ROVER
    if heartbeat.type in PLANE_TYPES:
        return ARDUPILOT_PLANE
    return ARDUPILOT


def personality_adapter(personality: str, frame: str = "copter") -> Adapter:
    """The adapter a SITL vehicle of ``personality`` and ``frame`` implements."""
    if personality == "ardupilot" and frame == "rover":
        return ARDUPILOT_ROVER
    return ADAPTERS[personality]
