"""Emulator physics speed: microseconds per ``Quadrotor.advance`` of one 200 Hz control tick.

Run: ``python benchmarks/bench_physics.py``.  Prints, for 1 kHz and 500 Hz physics,
the wall time of one 5 ms advance (5 or 2.5 steps on average, attitude loop every step),
the simulated/wall ratio, and both against :class:`NumpyQuadrotor`, a plain numpy
implementation of the same step measured in the same run.  Also the first-call JIT
cost (cold cache and warm cache, each in a fresh process) and the cost of the mocap
model per tick.

:class:`NumpyQuadrotor` is also the test suite's independent, matrix-form check of the
compiled kernel (``tests/sim_vehicle/test_dynamics.py``).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from flight.files import load_vehicle
from flight.frames import quaternion_from_euler
from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.attitude import AttitudeGains
from sim_vehicle.dynamics import Quadrotor
from sim_vehicle.mocap import MocapConfig, MocapModel
from sim_vehicle.motors import ROTOR_POSITION_SIGNS, ROTOR_YAW_SIGNS
from sim_vehicle.physics_kernel import compile_kernels
from sim_vehicle.vehicle_state import AttitudeSetpoint, RigidBodyState


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, v1 = a[0], a[1:]
    w2, v2 = b[0], b[1:]
    return np.concatenate(([w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)))


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class NumpyQuadrotor:
    """The same physics step as :class:`sim_vehicle.dynamics.Quadrotor`, in plain numpy
    matrix form (allocation matrix, rotation matrix, cross products): the reference."""

    def __init__(
        self,
        profile: VehicleProfile,
        *,
        physics_rate_hz: float = 1000.0,
        wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        self.m = profile.mass_kg
        self.j = np.array(profile.inertia_kg_m2)
        self.drag = np.array(profile.drag_coefficient_n_s_m)
        self.wind = np.array(wind_m_s, dtype=float)
        self.dt = 1.0 / physics_rate_hz
        self.rate = physics_rate_hz
        self.tau = profile.motor_time_constant_s
        self.f_max = profile.max_thrust_n / 4
        self.profile = profile
        d = profile.arm_length_m / math.sqrt(2)
        k = profile.yaw_torque_per_thrust_m
        pos = d * np.array(ROTOR_POSITION_SIGNS)
        # Rows: collective thrust, torque x (= y F), torque y (= -x F), torque z (= s k F).
        self.alloc = np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], k * np.array(ROTOR_YAW_SIGNS)])
        self.alloc_inv = np.linalg.inv(self.alloc)
        g = AttitudeGains.for_profile(profile)
        self.ka = np.array(g.attitude_p_1_s)
        self.kr = np.array(g.rate_p_1_s)
        self.kd = np.array(g.rate_d)
        self.rate_max = np.array(g.max_rate_rad_s)
        self.yaw_w = g.yaw_weight
        self.ka[2] /= self.yaw_w

    def _wrench(self, f: np.ndarray) -> tuple[float, np.ndarray]:
        w = self.alloc @ f
        return float(w[0]), w[1:]

    def _derivative(self, x: np.ndarray, thrust: float, torque: np.ndarray) -> np.ndarray:
        v, q, w = x[3:6], x[6:10], x[10:13]
        acc = (_rotation(q) @ np.array([0.0, 0.0, thrust]) - self.drag * (v - self.wind)) / self.m
        acc[2] -= GRAVITY_M_S2
        qdot = 0.5 * _quat_mul(q, np.concatenate(([0.0], w)))
        wdot = (torque - np.cross(w, self.j * w)) / self.j
        return np.concatenate((v, acc, qdot, wdot))

    def _tilt_priority_target(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """PX4 AttitudeControl::update: full tilt correction, yaw_weight of the yaw."""
        ez, ez_d = _rotation(q)[:, 2], _rotation(s)[:, 2]
        red = np.concatenate(([1.0 + ez @ ez_d], np.cross(ez, ez_d)))
        n = np.linalg.norm(red)
        if n < 1e-9 or abs(red[1] / n) > 1 - 1e-5 or abs(red[2] / n) > 1 - 1e-5:
            return s
        red = _quat_mul(red / n, q)
        mix = _quat_mul(red * np.array([1, -1, -1, -1]), s)
        if mix[0] < 0:
            mix = -mix
        w, z = np.clip(mix[[0, 3]], -1.0, 1.0)
        yaw = np.array(
            [math.cos(self.yaw_w * math.acos(w)), 0, 0, math.sin(self.yaw_w * math.asin(z))]
        )
        return _quat_mul(red, yaw)

    def _mix(self, thrust: float, torque: np.ndarray) -> np.ndarray:
        rp = self.alloc_inv[:, 1:3] @ torque[:2]
        spread = rp.max() - rp.min()
        if spread > self.f_max:
            rp *= self.f_max / spread
        c = max(thrust, 0.0) / 4
        c = min(c, self.f_max - rp.max())
        u = c + rp
        dy = self.alloc_inv[:, 3] * torque[2]
        room = np.where(dy > 0, np.maximum(self.f_max - u, 0.0), np.maximum(u, 0.0))
        nz = dy != 0
        g = min(1.0, float(np.min(room[nz] / np.abs(dy[nz])))) if nz.any() else 1.0
        commands: np.ndarray = np.clip(u + g * dy, 0.0, self.f_max)
        return commands

    def advance(
        self, state: RigidBodyState, setpoint: AttitudeSetpoint | None, duration_s: float
    ) -> RigidBodyState:
        return self.advance_steps(state, setpoint, round(duration_s * self.rate))

    def advance_steps(
        self, state: RigidBodyState, setpoint: AttitudeSetpoint | None, steps: int
    ) -> RigidBodyState:
        x = np.array(
            (*state.position_m, *state.velocity_m_s, *state.attitude, *state.angular_velocity_rad_s)
        )
        f = np.array(state.rotor_thrust_n)
        grounded = state.on_ground
        if setpoint is not None:
            s = np.array(setpoint.attitude) / np.linalg.norm(setpoint.attitude)
            thrust_sp = self.profile.thrust_n(setpoint.thrust)
            yaw_rate = setpoint.yaw_rate_rad_s or 0.0
        dt, eh, ef = self.dt, math.exp(-0.5 * self.dt / self.tau), math.exp(-self.dt / self.tau)
        weight = self.m * GRAVITY_M_S2 - self.drag[2] * self.wind[2]
        for _ in range(steps):
            thrust0, torque0 = self._wrench(f)
            if setpoint is not None:
                q, w = x[6:10], x[10:13]
                alpha = np.zeros(3) if grounded else self._derivative(x, thrust0, torque0)[10:13]
                e = _quat_mul(q * np.array([1, -1, -1, -1]), self._tilt_priority_target(q, s))
                if e[0] < 0:
                    e = -e
                rate_sp = 2.0 * self.ka * e[1:]
                rate_sp += yaw_rate * _rotation(q).T @ np.array([0.0, 0.0, 1.0])
                rate_sp = np.clip(rate_sp, -self.rate_max, self.rate_max)
                torque_cmd = self.j * (self.kr * (rate_sp - w) - self.kd * alpha)
                c = self._mix(thrust_sp, torque_cmd)
            else:
                c = np.zeros(4)
            f1 = c + (f - c) * ef
            if grounded:
                if f1.sum() <= weight:
                    f = f1
                    continue
                grounded = False
            fh = c + (f - c) * eh
            k1 = self._derivative(x, *self._wrench(f))
            k2 = self._derivative(x + 0.5 * dt * k1, *self._wrench(fh))
            k3 = self._derivative(x + 0.5 * dt * k2, *self._wrench(fh))
            k4 = self._derivative(x + dt * k3, *self._wrench(f1))
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            x[6:10] /= np.linalg.norm(x[6:10])
            f = f1
            if x[2] < 0:
                x[2] = 0.0
                x[5] = max(x[5], 0.0)
                if f.sum() <= weight:
                    grounded = True
                    q = x[6:10]
                    yaw = math.atan2(
                        2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2)
                    )
                    x[3:6] = 0.0
                    x[10:13] = 0.0
                    x[6:10] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        v = x.tolist()
        return RigidBodyState(
            (v[0], v[1], v[2]), (v[3], v[4], v[5]), (v[6], v[7], v[8], v[9]),
            (v[10], v[11], v[12]), tuple(f.tolist()), grounded,
        )  # fmt: skip


def _setpoints(profile: VehicleProfile, n: int) -> list[AttitudeSetpoint]:
    """A busy flight: roll/pitch/yaw all moving, thrust around hover."""
    out = []
    for i in range(n):
        t = i * 0.005
        q = quaternion_from_euler(0.2 * math.sin(3 * t), 0.15 * math.cos(2 * t), 0.5 * math.sin(t))
        out.append(AttitudeSetpoint(q, profile.hover_thrust * (1 + 0.1 * math.sin(5 * t))))
    return out


def _time_loop(
    model: object, state: RigidBodyState, setpoints: list[AttitudeSetpoint], steps: list[int]
) -> float:
    advance = model.advance_steps  # type: ignore[attr-defined]
    n = len(setpoints)
    t0 = time.perf_counter()
    for i in range(n):
        state = advance(state, setpoints[i], steps[i % len(steps)])
    return (time.perf_counter() - t0) / n


def _first_call_cost(cache_dir: str) -> float:
    code = (
        "import time; from sim_vehicle.physics_kernel import compile_kernels; "
        "t = time.perf_counter(); compile_kernels(); print(time.perf_counter() - t)"
    )
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip())


def _import_cost() -> float:
    code = (
        "import time; t = time.perf_counter(); import sim_vehicle.dynamics; "
        "print(time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", default="nano")
    parser.add_argument("--ticks", type=int, default=20000, help="5 ms advances per timing run")
    args = parser.parse_args()
    profile = load_vehicle(args.vehicle)
    compile_kernels()
    hover = profile.mass_kg * GRAVITY_M_S2 / 4
    start = RigidBodyState(
        (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (hover,) * 4, False
    )
    setpoints = _setpoints(profile, args.ticks)
    ref_ticks = max(200, args.ticks // 50)

    with tempfile.TemporaryDirectory() as cache:
        cold = _first_call_cost(cache)
        warm = _first_call_cost(cache)
    print(f"import sim_vehicle.dynamics (numba included): {_import_cost() * 1e3:.0f} ms")
    print(f"first-call JIT: cold cache {cold * 1e3:.0f} ms, warm on-disk cache {warm * 1e3:.0f} ms")
    print(
        f"vehicle {profile.name}, advance of one 5 ms control tick, "
        "attitude loop every physics step"
    )
    for rate, steps in ((1000.0, [5]), (500.0, [2, 3])):
        quad = Quadrotor(profile, physics_rate_hz=rate)
        reference = NumpyQuadrotor(profile, physics_rate_hz=rate)
        _time_loop(quad, start, setpoints[:1000], steps)
        fast = min(_time_loop(quad, start, setpoints, steps) for _ in range(3))
        slow = _time_loop(reference, start, setpoints[:ref_ticks], steps)
        print(
            f"  {rate:6.0f} Hz physics: numba {fast * 1e6:6.2f} us/tick "
            f"({0.005 / fast:7.0f}x real time)"
            f" | numpy reference {slow * 1e6:8.1f} us/tick ({0.005 / slow:5.1f}x)"
            f" | speed-up {slow / fast:5.0f}x"
        )
    quad = Quadrotor(profile)
    mocap = MocapModel(MocapConfig(rate_hz=200.0), np.random.default_rng(0))
    state = start
    n = args.ticks
    t0 = time.perf_counter()
    for i in range(n):
        state = quad.advance_steps(state, setpoints[i], 5)
        now = (i + 1) * 0.005
        mocap.capture(now, state)
        mocap.due(now)
    both = (time.perf_counter() - t0) / n
    print(
        f"  advance + 200 Hz mocap capture/due: {both * 1e6:6.2f} us/tick "
        f"({0.005 / both:7.0f}x real time)"
    )


if __name__ == "__main__":
    main()
