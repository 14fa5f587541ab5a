"""A point-mass multirotor with PX4's cascaded position controller, integrated at a fixed step.

The controller follows PX4's ``PositionControl`` (src/modules/mc_pos_control): a proportional
position loop whose output, plus the velocity feedforward, is the velocity setpoint; a PID velocity
loop whose output, plus the acceleration feedforward, is the acceleration setpoint. Setpoints are
per axis with NaN meaning "not controlled", as in PX4's ``trajectory_setpoint``: an axis with a
position is position-controlled, one with only a velocity is velocity-controlled, one with only an
acceleration is driven open loop. The velocity setpoint is limited to the speed limits, the
horizontal acceleration to the acceleration limit and to ``g tan(tilt_max)``, and the vertical
acceleration to the climb and sink limits. Gains default to PX4's (``MPC_XY_P``,
``MPC_XY_VEL_*_ACC``, ``MPC_Z_P``, ``MPC_Z_VEL_*_ACC``).

The airframe is a point mass: the thrust follows the commanded acceleration through a first-order
lag (the attitude loop), linear drag acts on the velocity relative to the air (which is how wind
pushes the vehicle), and the ground at ``down = 0`` (home) stops it. Roll and pitch are those that
point the thrust vector along the specific force ``a - g``; yaw follows its setpoint at a limited
rate. The battery drains with the current drawn, which grows with the thrust.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    "GRAVITY_M_S2",
    "BatteryConfig",
    "ControllerGains",
    "MotionLimits",
    "Multirotor",
    "Setpoint",
    "VehicleConfig",
    "VehicleState",
]

GRAVITY_M_S2 = 9.80665
NAN = math.nan
Vec3 = tuple[float, float, float]
_NAN3: Vec3 = (NAN, NAN, NAN)


def _vec(values: Vec3) -> NDArray[np.float64]:
    return np.array(values, dtype=np.float64)


def _tuple(arr: NDArray[np.float64]) -> Vec3:
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def wrap_pi(angle_rad: float) -> float:
    """The angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Setpoint:
    """What the position controller is asked to track, NED, NaN for "not set" per axis."""

    position_ned_m: Vec3 = _NAN3
    velocity_ned_m_s: Vec3 = _NAN3
    acceleration_ned_m_s2: Vec3 = _NAN3
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN

    @classmethod
    def hold(cls, position_ned_m: Vec3, yaw_rad: float = NAN) -> Setpoint:
        return cls(position_ned_m=position_ned_m, velocity_ned_m_s=(0.0, 0.0, 0.0), yaw_rad=yaw_rad)


@dataclass(frozen=True, slots=True)
class MotionLimits:
    """Speed, acceleration, tilt and yaw-rate limits applied by the controller."""

    max_xy_speed_m_s: float = 12.0
    max_up_speed_m_s: float = 3.0
    max_down_speed_m_s: float = 1.5
    max_xy_acceleration_m_s2: float = 5.0
    max_up_acceleration_m_s2: float = 4.0
    max_down_acceleration_m_s2: float = 3.0
    max_tilt_rad: float = math.radians(45.0)
    max_yaw_rate_rad_s: float = math.radians(45.0)


@dataclass(frozen=True, slots=True)
class ControllerGains:
    """PX4's multicopter position-control gains (defaults as in PX4 v1.14/1.15)."""

    xy_p: float = 0.95  # MPC_XY_P
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_p: float = 1.0  # MPC_Z_P
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    yaw_p: float = 2.8  # MC_YAW_P
    integral_limit_m_s2: float = 4.0
    integral_band_m_s: float = 1.0  # no integration while the velocity error is larger
    #: add the airframe's still-air drag at the velocity setpoint (PX4 has no such term; on a
    #: real vehicle the velocity integrator absorbs it, more slowly)
    drag_feedforward: bool = True


@dataclass(frozen=True, slots=True)
class BatteryConfig:
    """A LiPo pack: capacity, cell count, per-cell voltages, and currents drawn."""

    capacity_mah: float = 5000.0
    cells: int = 4
    v_charged_cell_v: float = 4.05  # BAT1_V_CHARGED
    v_empty_cell_v: float = 3.6  # BAT1_V_EMPTY
    internal_resistance_ohm: float = 0.02
    hover_current_a: float = 15.0  # about 20 minutes of hover on 5 Ah
    idle_current_a: float = 1.5  # armed, on the ground

    def __post_init__(self) -> None:
        if self.capacity_mah <= 0 or self.cells < 1:
            raise ValueError("battery.capacity_mah must be > 0 and battery.cells >= 1")


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """The airframe model."""

    gains: ControllerGains = field(default_factory=ControllerGains)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    thrust_time_constant_s: float = 0.05
    drag_per_s: float = 0.15  # linear drag: acceleration = -drag * (velocity - wind)
    land_detect_time_s: float = 0.3
    liftoff_acceleration_m_s2: float = 0.3  # net upward command needed to leave the ground

    def __post_init__(self) -> None:
        if self.thrust_time_constant_s <= 0:
            raise ValueError("vehicle.thrust_time_constant_s must be > 0")
        if self.drag_per_s < 0:
            raise ValueError("vehicle.drag_per_s must be >= 0")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The true state of the vehicle, NED relative to home, at ``time_s``."""

    time_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    acceleration_ned_m_s2: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    on_ground: bool
    landed: bool
    motors_on: bool
    battery_remaining: float  # 0..1
    battery_voltage_v: float
    battery_current_a: float
    battery_consumed_mah: float
    flight_time_s: float

    @property
    def altitude_m(self) -> float:
        """Height above home (up positive)."""
        return -self.position_ned_m[2]

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.velocity_ned_m_s[0], self.velocity_ned_m_s[1])


def attitude_from_specific_force(
    specific_force_ned: NDArray[np.float64], yaw_rad: float
) -> tuple[float, float]:
    """Roll and pitch (ZYX Euler) that align the body -z axis with the thrust direction.

    The thrust per unit mass is ``f = a - g``; the body z axis (down) is ``-f/|f|``. In the
    yaw-rotated frame, ``z_b = (sin(theta) cos(phi), -sin(phi), cos(theta) cos(phi))``.
    """
    norm = float(np.linalg.norm(specific_force_ned))
    if norm < 1e-6:
        return 0.0, 0.0
    t = specific_force_ned / norm
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    t_fwd = cy * t[0] + sy * t[1]
    t_right = -sy * t[0] + cy * t[1]
    roll = math.asin(max(-1.0, min(1.0, t_right)))
    pitch = math.atan2(-t_fwd, -t[2])
    return roll, pitch


class Multirotor:
    """The simulated airframe and its position controller. Not thread-safe; one owner steps it."""

    def __init__(self, config: VehicleConfig | None = None) -> None:
        self.config = config or VehicleConfig()
        self._t = 0.0
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._a = np.zeros(3)
        self._thrust_acc = np.zeros(3)  # net commanded acceleration (thrust minus gravity) now
        self._integral = np.zeros(3)
        self._prev_vel_err = np.zeros(3)
        self._yaw = 0.0
        self._euler_prev = (0.0, 0.0, 0.0)
        self._rates = (0.0, 0.0, 0.0)
        self._roll = 0.0
        self._pitch = 0.0
        self._on_ground = True
        self._ground_time_s = math.inf
        self._motors_on = False
        self._consumed_mah = 0.0
        self._current_a = 0.0
        self._flight_time_s = 0.0

    # --- control --------------------------------------------------------------------------

    def _acceleration_setpoint(
        self, sp: Setpoint, limits: MotionLimits, dt_s: float
    ) -> NDArray[np.float64]:
        g = self.config.gains
        pos_sp = _vec(sp.position_ned_m)
        vel_ff = _vec(sp.velocity_ned_m_s)
        acc_ff = _vec(sp.acceleration_ned_m_s2)
        kp = np.array([g.xy_p, g.xy_p, g.z_p])
        kv = np.array([g.xy_vel_p, g.xy_vel_p, g.z_vel_p])
        ki = np.array([g.xy_vel_i, g.xy_vel_i, g.z_vel_i])
        kd = np.array([g.xy_vel_d, g.xy_vel_d, 0.0])

        has_pos = np.isfinite(pos_sp)
        has_vel = np.isfinite(vel_ff)
        has_acc = np.isfinite(acc_ff)
        # velocity setpoint: P on position plus feedforward; velocity alone; or none (open loop)
        vel_sp = np.where(has_vel, vel_ff, 0.0)
        vel_sp = np.where(has_pos, kp * (np.nan_to_num(pos_sp) - self._p) + vel_sp, vel_sp)
        vel_controlled = has_pos | has_vel | ~has_acc  # an axis with nothing holds zero velocity

        # speed limits
        xy = vel_sp[:2]
        xy_norm = float(np.hypot(xy[0], xy[1]))
        if xy_norm > limits.max_xy_speed_m_s > 0:
            vel_sp[:2] = xy * (limits.max_xy_speed_m_s / xy_norm)
        vel_sp[2] = min(max(vel_sp[2], -limits.max_up_speed_m_s), limits.max_down_speed_m_s)

        vel_err = vel_sp - self._v
        d_err = (vel_err - self._prev_vel_err) / dt_s
        self._prev_vel_err = vel_err
        acc_sp = kv * vel_err + ki * self._integral + kd * d_err
        if g.drag_feedforward:
            acc_sp = acc_sp + self.config.drag_per_s * vel_sp
        acc_sp = np.where(vel_controlled, acc_sp, 0.0) + np.where(has_acc, acc_ff, 0.0)

        # acceleration and tilt limits (horizontal), climb/sink limits (vertical)
        max_xy_acc = min(
            limits.max_xy_acceleration_m_s2, GRAVITY_M_S2 * math.tan(limits.max_tilt_rad)
        )
        a_xy = float(np.hypot(acc_sp[0], acc_sp[1]))
        saturated_xy = a_xy > max_xy_acc
        if saturated_xy:
            acc_sp[:2] *= max_xy_acc / a_xy
        a_z = min(
            max(acc_sp[2], -limits.max_up_acceleration_m_s2), limits.max_down_acceleration_m_s2
        )
        saturated_z = a_z != acc_sp[2]
        acc_sp[2] = a_z

        # integrate only where not saturated and not in a large transient (conditional
        # anti-windup; PX4 integrates the error reduced by the saturation instead)
        grow = np.array([not saturated_xy, not saturated_xy, not saturated_z]) & vel_controlled
        grow &= np.abs(vel_err) < g.integral_band_m_s
        self._integral = np.where(grow, self._integral + vel_err * dt_s, self._integral)
        lim = g.integral_limit_m_s2 / np.maximum(ki, 1e-6)
        self._integral = np.clip(self._integral, -lim, lim)
        return acc_sp

    def _yaw_step(self, sp: Setpoint, limits: MotionLimits) -> float:
        if math.isfinite(sp.yaw_rad):
            rate = self.config.gains.yaw_p * wrap_pi(sp.yaw_rad - self._yaw)
        elif math.isfinite(sp.yaw_rate_rad_s):
            rate = sp.yaw_rate_rad_s
        else:
            rate = 0.0
        return min(max(rate, -limits.max_yaw_rate_rad_s), limits.max_yaw_rate_rad_s)

    # --- integration ----------------------------------------------------------------------

    def step(
        self,
        dt_s: float,
        *,
        motors_on: bool,
        setpoint: Setpoint | None,
        limits: MotionLimits,
        wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance the model by ``dt_s``. ``setpoint`` None with motors on means idle thrust."""
        cfg = self.config
        self._motors_on = motors_on
        gravity = np.array([0.0, 0.0, GRAVITY_M_S2])
        yaw_rate = 0.0
        if motors_on and setpoint is not None:
            acc_cmd = self._acceleration_setpoint(setpoint, limits, dt_s)
            yaw_rate = self._yaw_step(setpoint, limits)
        elif motors_on:
            acc_cmd = np.array([0.0, 0.0, 0.5 * GRAVITY_M_S2])  # idle: less thrust than weight
        else:
            acc_cmd = gravity.copy()  # motors off: no thrust at all
            self._integral[:] = 0.0

        alpha = min(1.0, dt_s / cfg.thrust_time_constant_s)
        self._thrust_acc += alpha * (acc_cmd - self._thrust_acc)

        if self._on_ground:
            lifting = motors_on and acc_cmd[2] < -cfg.liftoff_acceleration_m_s2
            if not lifting:
                self._integral[:] = 0.0
                self._prev_vel_err[:] = 0.0
                self._thrust_acc = np.minimum(self._thrust_acc, [0.0, 0.0, 0.0])
                self._thrust_acc[:2] = 0.0
                self._v[:] = 0.0
                self._a[:] = 0.0
                self._p[2] = 0.0
                self._update_attitude(np.array([0.0, 0.0, -GRAVITY_M_S2]), dt_s)
                self._yaw = wrap_pi(self._yaw + (yaw_rate if motors_on else 0.0) * dt_s)
                self._ground_time_s += dt_s
                self._advance_time_and_battery(dt_s, airborne=False)
                return
            self._on_ground = False
            self._ground_time_s = 0.0

        wind = _vec(wind_ned_m_s)
        drag = -cfg.drag_per_s * (self._v - wind)
        self._a = self._thrust_acc + drag
        v_new = self._v + self._a * dt_s
        p_new = self._p + 0.5 * (self._v + v_new) * dt_s
        if p_new[2] >= 0.0:  # touched the ground
            p_new[2] = 0.0
            v_new[:] = 0.0
            self._on_ground = True
            self._ground_time_s = 0.0
        self._p, self._v = p_new, v_new
        self._yaw = wrap_pi(self._yaw + yaw_rate * dt_s)
        specific_force = self._thrust_acc - gravity if motors_on else np.zeros(3)
        self._update_attitude(specific_force, dt_s)
        self._advance_time_and_battery(dt_s, airborne=True)

    def _update_attitude(self, specific_force: NDArray[np.float64], dt_s: float) -> None:
        roll, pitch = attitude_from_specific_force(specific_force, self._yaw)
        if not self._motors_on and not self._on_ground:
            roll, pitch = self._roll, self._pitch  # tumbling is not modelled: keep the last
        prev = self._euler_prev
        self._rates = (
            (roll - prev[0]) / dt_s,
            (pitch - prev[1]) / dt_s,
            wrap_pi(self._yaw - prev[2]) / dt_s,
        )
        self._euler_prev = (roll, pitch, self._yaw)
        self._roll, self._pitch = roll, pitch

    def _advance_time_and_battery(self, dt_s: float, *, airborne: bool) -> None:
        bat = self.config.battery
        self._t += dt_s
        if airborne and self._motors_on:
            self._flight_time_s += dt_s
            thrust_ratio = float(np.linalg.norm(self._thrust_acc - [0.0, 0.0, GRAVITY_M_S2]))
            thrust_ratio /= GRAVITY_M_S2
            current = bat.hover_current_a * max(thrust_ratio, 0.2) ** 1.5
        elif self._motors_on:
            current = bat.idle_current_a
        else:
            current = 0.2  # avionics
        self._current_a = current
        self._consumed_mah = min(bat.capacity_mah, self._consumed_mah + current * dt_s / 3.6)

    # --- state ----------------------------------------------------------------------------

    def set_battery_remaining(self, fraction: float) -> None:
        """Set the state of charge (0..1), as a fault injection or a fresh pack."""
        fraction = min(max(fraction, 0.0), 1.0)
        self._consumed_mah = (1.0 - fraction) * self.config.battery.capacity_mah

    def reset_integrators(self) -> None:
        self._integral[:] = 0.0
        self._prev_vel_err[:] = 0.0

    @property
    def state(self) -> VehicleState:
        bat = self.config.battery
        remaining = max(0.0, 1.0 - self._consumed_mah / bat.capacity_mah)
        v_cell = bat.v_empty_cell_v + (bat.v_charged_cell_v - bat.v_empty_cell_v) * remaining
        voltage = bat.cells * v_cell - self._current_a * bat.internal_resistance_ohm
        return VehicleState(
            time_s=self._t,
            position_ned_m=_tuple(self._p),
            velocity_ned_m_s=_tuple(self._v),
            acceleration_ned_m_s2=_tuple(self._a),
            roll_rad=self._roll,
            pitch_rad=self._pitch,
            yaw_rad=self._yaw,
            roll_rate_rad_s=self._rates[0],
            pitch_rate_rad_s=self._rates[1],
            yaw_rate_rad_s=self._rates[2],
            on_ground=self._on_ground,
            landed=self._on_ground and self._ground_time_s >= self.config.land_detect_time_s,
            motors_on=self._motors_on,
            battery_remaining=remaining,
            battery_voltage_v=voltage,
            battery_current_a=self._current_a,
            battery_consumed_mah=self._consumed_mah,
            flight_time_s=self._flight_time_s,
        )
