"""What the two firmware simulators do that their airframe profiles do not say.

``sim-vehicle --autopilot px4 --vehicle px4_sih`` and ``--autopilot ardupilot --vehicle
arducopter_sitl`` fly the airframes of PX4 SITL's SIH quadrotor and ArduCopter SITL's ``quad``
(``flight/vehicles/*.yaml``: mass, inertia, rotors, drag, each from the firmware's parameters).
This table adds, for exactly those pairs (``--firmware-model auto``, the default; ``off`` leaves
them out), what the firmware does beyond the airframe and changes a flight:

* the estimate the offboard side flies on with ``--pose-source autopilot``
  (:mod:`sim_vehicle.estimate`);
* the thrust the vehicle really needs, where it differs from what its parameters say;
* the attitude loop's speed, where the firmware's differs from its P gain alone, and ArduCopter's
  shaping of the attitude asked for, with its rate feed-forward;
* how long the estimator takes before arming is allowed, and the motors after it;
* the heading it boots at.

Every number is measured on the firmware in ``../shared/firmware`` (``benchmarks/fidelity.py``
re-measures them; the step responses are pinned in ``tests/e2e/fidelity_firmware.json``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from flight.vehicle import GRAVITY_M_S2, VehicleProfile
from sim_vehicle.attitude import AttitudeGains
from sim_vehicle.estimate import EstimateErrorConfig

__all__ = ["FIRMWARE_MODELS", "FirmwareModel", "firmware_model"]


@dataclass(frozen=True, slots=True)
class FirmwareModel:
    """One firmware's behaviour beyond its airframe (None: as the profile says).

    Attributes
    ----------
    estimate:
        The error of LOCAL_POSITION_NED (and ODOMETRY) against the truth.
    hover_thrust:
        The normalized thrust that really holds the vehicle up (the profile's ``max_thrust_n`` is
        scaled to give it); the autopilot's hover-thrust parameter stays the profile's.
    attitude_time_constant_s:
        The emulated attitude loop's time constant in place of the profile's.
    estimator_ready_s:
        Simulated time before arming is allowed.
    hover_thrust_param:
        What the autopilot's hover-thrust parameter (``MPC_THR_HOVER``, ``MOT_THST_HOVER``)
        reads, where it is not the profile's hover thrust.
    control_delay_s:
        Delay between a setpoint arriving and the attitude loop acting on it, beyond the
        emulator's own (whole 10 ms ticks).
    thrust_delayed:
        Whether the thrust asked waits ``control_delay_s`` too (False: it acts at once).
    start_yaw_rad:
        The heading the vehicle boots at (ENU: 0 east, pi/2 north); a seed mission's yaw 0 then
        turns it through its first seconds, which shakes x and y.
    spool_delay_s, spool_time_s:
        After arming, no lift for ``spool_delay_s``, then a linear spool-up over ``spool_time_s``.
    liftoff_speed_m_s:
        A vehicle lifting off stays on the floor until its climb rate reaches this (0: it leaves
        as soon as its thrust exceeds its weight).
    sensor_smoothing_s:
        Time constant of the tracker through which the sensors (hence the estimate) and the
        firmware simulator's truth see the physics (:mod:`sim_vehicle.smoothing`; 0: none).
    input_shaping_s, input_accel_max_rad_s2:
        ArduCopter's shaping of the attitude asked for (:mod:`sim_vehicle.shaping`): its time
        constant (0: none) and the largest angular acceleration of the target, body x, y, z.
    roll_pitch_gains:
        Roll and pitch gains of the attitude loop, ``(K_a, K_r, K_d)`` as in
        :class:`sim_vehicle.attitude.AttitudeGains`, in place of the tuning from the attitude
        time constant (which still tunes yaw).
    source:
        Where the numbers come from.
    """

    estimate: EstimateErrorConfig = field(default_factory=EstimateErrorConfig)
    hover_thrust: float | None = None
    attitude_time_constant_s: float | None = None
    estimator_ready_s: float | None = None
    hover_thrust_param: float | None = None
    control_delay_s: float = 0.0
    thrust_delayed: bool = True
    start_yaw_rad: float = 0.0
    spool_delay_s: float = 0.0
    spool_time_s: float = 0.0
    liftoff_speed_m_s: float = 0.0
    sensor_smoothing_s: float = 0.0
    input_shaping_s: float = 0.0
    input_accel_max_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_pitch_gains: tuple[float, float, float] | None = None
    source: str = ""

    def airframe(self, vehicle: VehicleProfile) -> VehicleProfile:
        """The vehicle the physics flies: ``vehicle`` with this model's thrust and attitude loop."""
        if self.hover_thrust is not None:
            vehicle = dataclasses.replace(vehicle, max_thrust_n=vehicle.mass_kg * GRAVITY_M_S2 / self.hover_thrust)
        if self.attitude_time_constant_s is not None:
            vehicle = dataclasses.replace(vehicle, attitude_time_constant_s=self.attitude_time_constant_s)
        return vehicle

    def attitude_gains(self, airframe: VehicleProfile) -> AttitudeGains | None:
        """The attitude loop's gains for ``airframe`` (:meth:`airframe`'s); None: tuned from the profile."""
        if self.roll_pitch_gains is None:
            return None
        tuned = AttitudeGains.for_profile(airframe)
        ka, kr, kd = self.roll_pitch_gains
        return dataclasses.replace(tuned, attitude_p_1_s=(ka, ka, tuned.attitude_p_1_s[2]),
                                   rate_p_1_s=(kr, kr, tuned.rate_p_1_s[2]), rate_d=(kd, kd, tuned.rate_d[2]))


FIRMWARE_MODELS: Mapping[tuple[str, str], FirmwareModel] = MappingProxyType({
    ("px4", "px4_sih"): FirmwareModel(
        # EKF2 on SIH's GNSS (EKF2_HGT_REF 0, baro height), against HIL_STATE_QUATERNION's truth
        # in a 150 s hover at --speed 5 facing east: position 10.3 / 16.0 / 6.6 cm (E / N / U), velocity
        # 13.1 / 23.8 / 9.4 cm/s (the stack reads only the position), correlation times of the
        # position error 4.4 / 3.2 / 1.7 s, position and velocity errors correlated 0.85-0.93.
        # Measured facing east (yaw 0): the larger error is the vehicle's left, not north. Since the
        # missions hold the boot heading (north), the firmware's x errors are the larger (hover 3.9 /
        # 2.1 cm x / y, trajectory 2 2.9 / 2.3 cm, where facing east they were 3.2 / 3.7 and 1.9 /
        # 2.9 cm): the error turns with the vehicle.
        estimate=EstimateErrorConfig(position_sd_m=(0.103, 0.160, 0.066), velocity_sd_m_s=(0.131, 0.238, 0.094),
                                     correlation_time_s=(4.4, 3.2, 1.7), body_frame=True),
        # Arming is TEMPORARILY_REJECTED for the first 4 s after start (EKF2 not yet aligned).
        estimator_ready_s=4.0,
        # MPC_THR_HOVER stays at its default 0.5, while SIH hovers at 9.81 / 20 = 0.4905.
        hover_thrust_param=0.5,
        # The measured roll step starts 0.136 s after it is asked for (10 % of the way), the
        # emulator's loop alone 0.084 s: EKF2, the rate loop's scheduling and the link at --speed 5
        # (a millisecond of the wall is 5 ms of SIH's time) add about 50 ms there. Smooth commands
        # say less: through trajectory 1 (x1 and x1.5) the firmware's ATTITUDE follows the roll asked
        # for as a 0.10 s delay and a 0.11-0.12 s lag, the emulator's with 50 ms as 0.18 s and 0.11 s,
        # with 30 ms 0.14-0.15 s and 0.12-0.14 s; and with 50 ms trajectory 1 at 1.5x tracked 1.4-1.5x
        # worse than on the firmware (11.4 / 11.8 / 9.5 cm against 8.2 / 7.6 / 6.4). 30 ms keeps every
        # seed mission at both speeds within 1.5x. The whole step's response, fitted as a delay and
        # a lag (flight.identification.delay_and_lag, pinned in tests/e2e/test_fidelity.py): the
        # firmware 0.106-0.108 s + 0.148-0.150 s in three runs, the emulator with 30 ms 0.116 s +
        # 0.150-0.155 s on every seed (the step's 10 % delay, 0.08-0.20 s on the firmware and
        # 0.00-0.22 s over eight seeds here, moves with the roll held just before the step).
        control_delay_s=0.03,
        # ... on the attitude only: the thrust asked goes straight to the mixer (mc_rate_control's
        # thrust_body), while the attitude waits on EKF2's estimate and the angle loop. With the
        # estimate as pose and a bias learning at 5 m/s^2 per sqrt(s), the firmware flew the slow
        # helix at 1.2-1.4 / 1.0 / 0.7 cm and the zig-zag at 1.3-1.4 / 1.1 / 1.0-1.2 cm (two runs); this
        # model with the thrust delayed too at 4.9 / 4.5 / 5.8 and 4.4 / 5.6 / 5.9 cm, with the thrust
        # at once at 1.5 / 0.7 / 0.7 and 1.4 / 0.9 / 0.9 cm (three seeds). The roll step's fit is the
        # same either way (0.116 + 0.152 s); without the fast bias the helix, zig-zag and trajectory 1
        # move by 0.2 cm or less (the helix's z 1.65 to 1.47 cm).
        thrust_delayed=False,
        # SIH starts facing north: ATTITUDE_QUATERNION's first yaw is 1.571 rad ENU.
        start_yaw_rad=1.5708,
        source="PX4 SITL SIH (PX4-Autopilot main 02e73e3b6f48), measured by benchmarks/fidelity.py",
    ),
    ("ardupilot", "arducopter_sitl"): FirmwareModel(
        # EKF3 on SITL's ideal GNSS: against SIM_STATE in a 150 s hover at --speedup 10 it differs
        # by 0.4-0.7 cm and 0.4-1.0 cm/s, no more than SIM_STATE's own 1e-7 deg steps and its
        # time-stamping at 10x explain. Flights on it hover with 0.8 mm average x / y errors and
        # 0.1-0.2 cm/s velocity errors: a 0.5 mm wander of about half a second gives both.
        estimate=EstimateErrorConfig(position_sd_m=(0.0005, 0.0005, 0.0002), velocity_sd_m_s=(0.0, 0.0, 0.0),
                                     correlation_time_s=(0.5, 0.5, 0.5)),
        # With GUID_OPTIONS bit 3 the hover holds at a thrust of 0.369, not MOT_THST_HOVER's 0.39:
        # ArduPilot scales thrust by the battery voltage (MOT_BAT_VOLT_MAX) before its MOT_THST_EXPO
        # curve, which SITL's motor model undoes only at full voltage.
        hover_thrust=0.369,
        # ArduCopter shapes the attitude asked for before its angle loop and feeds the shaped
        # target's rate forward (AC_AttitudeControl::input_quaternion, ATC_RATE_FF_ENAB 1):
        # ATC_INPUT_TC 0.15 s, ATC_ACCEL_R_MAX = ATC_ACCEL_P_MAX 110000 and ATC_ACCEL_Y_MAX 27000
        # cdeg/s^2, the running firmware's (PARM records of its dataflash log; sim_vehicle/shaping.py).
        input_shaping_s=0.15,
        input_accel_max_rad_s2=(math.radians(1100.0), math.radians(1100.0), math.radians(270.0)),
        # Its angle loop ATC_ANG_RLL_P = ATC_ANG_PIT_P 4.5 1/s; the rate loop's 60 1/s (no D) is fitted
        # to the measured 6 deg roll step, which rises (10-90 %) in 0.302 s with 0.3 % overshoot.
        # ATC_RAT_RLL_P 0.135 through SITL's + frame (half the output on each of two rotors 0.175 m
        # out, 18.9 N each, Ixx 0.023 kg m^2) would be 19-21 1/s: the step then overshoots 5.6 %,
        # where the firmware's D on the rate error and its I add what this P-only loop lacks.
        # With the fitted loop the step rises in 0.289 s with no overshoot, and trajectory 1 at 1.5x
        # follows the roll asked for as 0.06 s + 0.13 s (the firmware 0.04 s + 0.10 s; the single
        # 0.29 s loop this replaced, fitted to the step alone, 0.10 s + 0.12 s and 1.4-1.5x the
        # firmware's errors).
        roll_pitch_gains=(4.5, 60.0, 0.0),
        # Yaw keeps the tuning of a 0.29 s loop times three (the missions hold the boot heading).
        attitude_time_constant_s=0.29,
        # No delay beyond the emulator's own tick. The whole roll step, fitted as a delay and a lag
        # (flight.identification.delay_and_lag): the firmware 0.038-0.042 s + 0.142-0.144 s in three
        # runs; the shaped loop with no delay 0.040 s + 0.138 s, with 20 ms (the step's 10 % point, 0.055-0.081 s
        # in five runs, had asked for it) 0.060 s + 0.136 s. Trajectory 1 at 1.5x had said the same:
        # the firmware's roll follows the roll asked for 20 ms earlier than the emulator's did.
        control_delay_s=0.0,
        # SITL's quad boots facing 4.7 deg west of north: the first yaw is 1.653 rad ENU.
        start_yaw_rad=1.6533,
        # Armed at 43.28 s, "vehicle reports armed" at 44.07 s, seen to lift off at 46.02 s with the
        # stack asking 0.45-0.50 against a hover at 0.369: no lift for 2.3 s, then MOT_SPOOL_TIME's 0.5 s.
        # (The dataflash log of another take-off: MOTB.ThrOut 0 for 2.48 s after arming, then the
        # command in full; the linear spool from 2.3 to 2.8 s gives the same impulse.)
        spool_delay_s=2.3,
        spool_time_s=0.5,
        # SITL's ground contact (SIM_Aircraft::update_position, GROUND_BEHAVIOR_NO_MOVEMENT) puts a
        # vehicle back on the floor in every physics step in which it is still within 1 mm of it,
        # removing only a downward velocity: a vehicle lifting off stays there, its climb rate
        # growing, until it climbs 1 mm in one step, 1.2 m/s at SIM_RATE_HZ 1200. Its dataflash log
        # (SIM2.PD held at the floor for 0.58 s while SIM2.VD grew to -1.23 m/s, then released)
        # shows it, and the overshoot it leaves: 16 cm above a take-off asking 0.5 m/s.
        liftoff_speed_m_s=1.2,
        # ... and feeds its sensors and SIM_STATE from a tracker of the physics (Aircraft::smooth_sensors,
        # time constant 0.1 s): on the floor they creep up to the climb rate times 0.1 s (SIM.Alt
        # 0.12 m at the release), and the stack sees the vehicle leave that much early.
        sensor_smoothing_s=0.1,
        source="ArduCopter SITL (ArduPilot master 90700977c553), measured by benchmarks/fidelity.py",
    ),
})
"""Keyed by (``--autopilot``, the vehicle profile's ``name``)."""


def firmware_model(flavour: str, vehicle_name: str) -> FirmwareModel | None:
    """The model of the firmware that flies ``vehicle_name`` under ``flavour``, if there is one."""
    return FIRMWARE_MODELS.get((flavour, vehicle_name))
