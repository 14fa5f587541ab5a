"""Telemetry of the mock autopilot: which stream is due on which link, and each message's content.

Each link has its own interval per stream (:attr:`sitl.autopilot.link.Link.intervals_s`, set from
its rates and by SET_MESSAGE_INTERVAL). A stream that is due is built once from the current state
and sent on every link it is due on; a late stream is sent once, not in a burst. The messages say
what PX4 would: a quadrotor's HEARTBEAT with PX4's custom mode, sensor health in SYS_STATUS, no
position while the GPS is lost, battery state against the BAT_*_THR parameters.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Any

from mission.frames import geodetic_to_ned
from sitl.autopilot.core import LOGGER_NAME
from sitl.autopilot.link import mavlink2
from sitl.autopilot.modes import FlightMode, custom_mode_of

if TYPE_CHECKING:
    from sitl.autopilot.core import AutopilotCore

__all__ = ["Telemetry"]

log = logging.getLogger(LOGGER_NAME)

_M = mavlink2
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
    | _M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _M.MAV_SYS_STATUS_AHRS
    | _M.MAV_SYS_STATUS_SENSOR_BATTERY
    | _M.MAV_SYS_STATUS_PREARM_CHECK
)
_CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | _M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
)
_PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reports itself as PX4 v1.15.0


class Telemetry:
    """Builds and schedules the streamed messages of one autopilot from its shared state."""

    def __init__(self, core: AutopilotCore) -> None:
        self._core = core

    def next_due(self) -> float:
        """When the next stream is due on any link (loop time, s; inf when none is on)."""
        due = math.inf
        for link in self._core.links:
            for name, interval in link.intervals_s.items():
                if interval is not None:
                    due = min(due, link.next_due_s[name])
        return due

    def send_due(self, now: float) -> None:
        """Send every stream due at ``now`` on each link; each message is built once per call."""
        built: dict[str, Any] = {}
        for link in self._core.links:
            for name, interval in link.intervals_s.items():
                if interval is None or link.next_due_s[name] > now:
                    continue
                due = link.next_due_s[name] + interval
                link.next_due_s[name] = due if due > now else now + interval  # no bursts
                if name == "HEARTBEAT" and self._core.fault_state.heartbeat_lost:
                    continue
                if name not in built:
                    built[name] = self.build(name)
                msg = built[name]
                if msg is not None:
                    self._core.send(link, msg)

    def flush_statustext(self) -> None:
        """Send the commander's queued STATUSTEXT messages on every link."""
        outbox = self._core.commander.outbox
        while outbox:
            severity, text = outbox.popleft()
            log.info("STATUSTEXT %s", text)
            self._core.broadcast(_M.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def build(self, name: str) -> Any:
        """The current message ``name`` (a stream or AUTOPILOT_VERSION), or None when it cannot
        be sent now (no position)."""
        builder = getattr(self, f"_msg_{name.lower()}")
        msg: Any = builder()
        return msg

    def _msg_heartbeat(self) -> Any:
        cmd = self._core.commander
        base = (
            _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | _M.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if cmd.mode is not FlightMode.OFFBOARD:
            base |= _M.MAV_MODE_FLAG_AUTO_ENABLED
        if cmd.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        if cmd.failsafe is not None:
            status = _M.MAV_STATE_CRITICAL
        elif cmd.armed:
            status = _M.MAV_STATE_ACTIVE
        else:
            status = _M.MAV_STATE_STANDBY
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_QUADROTOR,
            _M.MAV_AUTOPILOT_PX4,
            base,
            custom_mode_of(cmd.mode),
            status,
            3,
        )

    def _msg_sys_status(self) -> Any:
        vs = self._core.vehicle.state
        fs = self._core.fault_state
        health = _SENSORS
        if fs.gps_lost:
            health &= ~_M.MAV_SYS_STATUS_SENSOR_GPS
        if self._core.commander.prearm_failure(self._core.sim_t, vs, self._core.health) is not None:
            health &= ~_M.MAV_SYS_STATUS_PREARM_CHECK
        if vs.battery_remaining <= self._core.params.get("BAT_CRIT_THR"):
            health &= ~_M.MAV_SYS_STATUS_SENSOR_BATTERY
        link_drop = 0
        return _M.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            health,
            250,  # load, per mille
            int(vs.battery_voltage_v * 1000),
            int(vs.battery_current_a * 100),
            round(vs.battery_remaining * 100),
            link_drop,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _msg_system_time(self) -> Any:
        return _M.MAVLink_system_time_message(int(time.time() * 1e6), self._core.time_boot_ms())

    def _msg_gps_raw_int(self) -> Any:
        vs = self._core.vehicle.state
        usec = int(self._core.now() * 1e6)
        if self._core.fault_state.gps_lost:
            return _M.MAVLink_gps_raw_int_message(
                usec, _M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0,
                0, 0, 0, 0, 0, 0,
            )
        geo = self._core.geodetic(vs)
        vn, ve, _ = vs.velocity_ned_m_s
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if vs.ground_speed_m_s > 0.2 else 0.0
        return _M.MAVLink_gps_raw_int_message(
            usec,
            _M.GPS_FIX_TYPE_3D_FIX,
            round(geo.lat_deg * 1e7),
            round(geo.lon_deg * 1e7),
            round(geo.alt_amsl_m * 1000),
            70,  # eph, cm (HDOP 0.7)
            100,  # epv
            round(vs.ground_speed_m_s * 100),
            round(cog * 100) % 36000,
            14,
            round(geo.alt_amsl_m * 1000),  # ellipsoid height: no geoid model
            500,  # h_acc, mm
            800,  # v_acc
            200,  # vel_acc, mm/s
            0,
            0,
        )

    def _msg_attitude(self) -> Any:
        vs = self._core.vehicle.state
        return _M.MAVLink_attitude_message(
            self._core.time_boot_ms(),
            vs.roll_rad,
            vs.pitch_rad,
            vs.yaw_rad,
            vs.roll_rate_rad_s,
            vs.pitch_rate_rad_s,
            vs.yaw_rate_rad_s,
        )

    def _msg_attitude_quaternion(self) -> Any:
        vs = self._core.vehicle.state
        q = _quaternion_from_euler(vs.roll_rad, vs.pitch_rad, vs.yaw_rad)
        return _M.MAVLink_attitude_quaternion_message(
            self._core.time_boot_ms(),
            q[0],
            q[1],
            q[2],
            q[3],
            vs.roll_rate_rad_s,
            vs.pitch_rate_rad_s,
            vs.yaw_rate_rad_s,
            [0.0, 0.0, 0.0, 0.0],
        )

    def _msg_local_position_ned(self) -> Any:
        if self._core.fault_state.gps_lost:
            return None  # no valid local position estimate
        vs = self._core.vehicle.state
        p, v = vs.position_ned_m, vs.velocity_ned_m_s
        return _M.MAVLink_local_position_ned_message(
            self._core.time_boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2]
        )

    def _msg_global_position_int(self) -> Any:
        if self._core.fault_state.gps_lost:
            return None
        vs = self._core.vehicle.state
        geo = self._core.geodetic(vs)
        v = vs.velocity_ned_m_s
        hdg = round(math.degrees(vs.yaw_rad) % 360.0 * 100) % 36000
        return _M.MAVLink_global_position_int_message(
            self._core.time_boot_ms(),
            round(geo.lat_deg * 1e7),
            round(geo.lon_deg * 1e7),
            round(geo.alt_amsl_m * 1000),
            round((geo.alt_amsl_m - self._core.home.alt_amsl_m) * 1000),
            _clip16(v[0] * 100),
            _clip16(v[1] * 100),
            _clip16(v[2] * 100),
            hdg,
        )

    def _msg_vfr_hud(self) -> Any:
        vs = self._core.vehicle.state
        geo = self._core.geodetic(vs)
        v, w = vs.velocity_ned_m_s, self._core.wind
        air = math.hypot(v[0] - w[0], v[1] - w[1])
        throttle = 0 if not vs.motors_on else 50
        return _M.MAVLink_vfr_hud_message(
            air,
            vs.ground_speed_m_s,
            round(math.degrees(vs.yaw_rad) % 360.0) % 360,
            throttle,
            geo.alt_amsl_m,
            -vs.velocity_ned_m_s[2],
        )

    def _msg_battery_status(self) -> Any:
        vs = self._core.vehicle.state
        bat = self._core.config.vehicle.battery
        cell_mv = min(int(vs.battery_voltage_v / bat.cells * 1000), 65534)
        voltages = [cell_mv] * min(bat.cells, 10) + [65535] * (10 - min(bat.cells, 10))
        remaining = vs.battery_remaining
        if remaining <= self._core.params.get("BAT_EMERGEN_THR"):
            charge = _M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif remaining <= self._core.params.get("BAT_CRIT_THR"):
            charge = _M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif remaining <= self._core.params.get("BAT_LOW_THR"):
            charge = _M.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            charge = _M.MAV_BATTERY_CHARGE_STATE_OK
        current = max(vs.battery_current_a, 0.01)
        time_remaining = int(remaining * bat.capacity_mah / 1000.0 / current * 3600.0)
        return _M.MAVLink_battery_status_message(
            0,
            _M.MAV_BATTERY_FUNCTION_ALL,
            _M.MAV_BATTERY_TYPE_LIPO,
            2500,  # 25 degC
            voltages,
            int(vs.battery_current_a * 100),
            int(vs.battery_consumed_mah),
            -1,
            round(remaining * 100),
            time_remaining,
            charge,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _msg_extended_sys_state(self) -> Any:
        vs = self._core.vehicle.state
        return _M.MAVLink_extended_sys_state_message(
            _M.MAV_VTOL_STATE_UNDEFINED, int(self._core.commander.landed_state(vs))
        )

    def _msg_home_position(self) -> Any:
        home = self._core.home
        n, e, d = geodetic_to_ned(home, self._core.origin).as_array()
        return _M.MAVLink_home_position_message(
            round(home.lat_deg * 1e7),
            round(home.lon_deg * 1e7),
            round(home.alt_amsl_m * 1000),
            float(n),
            float(e),
            float(d),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self._core.now() * 1e6),
        )

    def _msg_autopilot_version(self) -> Any:
        uid = 0x5745_4544_5343_4F55  # "WEEDSCOU"
        return _M.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            _PX4_VERSION,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
            [0] * 18,
        )


def _clip16(value: float) -> int:
    return max(-32768, min(32767, round(value)))


def _quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
