"""Autopilot: commander rules, offboard failsafe, controller performance, mixer limits, input."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc_offboard.errors import ConfigError, InputError
from pmpc_offboard.frames import quat_from_euler
from pmpc_offboard.mavlink_enums import MavLandedState, MavResult
from sim_bridge.core.airframe import Airframe, TrueParams
from sim_bridge.core.autopilot.control_allocation import AllocationModel, EscMap, Mixer
from sim_bridge.core.autopilot.modes import FlightMode
from sim_bridge.core.autopilot.params import AutopilotParams
from sim_bridge.core.autopilot.stack import Autopilot
from sim_bridge.core.environment import Wind
from sim_bridge.core.rotor_maps import rotor_commands_to_speeds, torque_inputs_from_rotor_speeds
from sim_bridge.core.scenario import Scenario
from sim_bridge.core.simulation import Simulation

OMEGA_MIN, OMEGA_MAX = 110.0, 860.0
SP_PERIOD_S = 0.05  # 20 Hz, like MAVSDK's offboard resend rate


def _mix(
    thrust: float, m_r: float, m_p: float, m_y: float, mixer: Mixer | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Return (rotor commands u, rotor speeds [rad/s], collective) of the quad-X mix."""
    u = (mixer if mixer is not None else Mixer()).mix(thrust, m_r, m_p, m_y)
    omega = EscMap(Airframe()).speeds(*u, TrueParams())
    return np.array(u), omega, 0.25 * sum(u)


def _hover_sim(**kw: object) -> Simulation:
    sim = Simulation(**kw)  # type: ignore[arg-type]
    sim.reset(in_air=True)
    return sim


def _stream(sim: Simulation, send: Callable[[float], None], duration_s: float) -> None:
    for _ in range(round(duration_s / SP_PERIOD_S)):
        send(sim.t_s)
        sim.advance(SP_PERIOD_S)


def _attitude_sender(sim: Simulation, q: np.ndarray) -> Callable[[float], None]:
    hover = sim.autopilot.allocation.hover_thrust_norm
    return lambda t: sim.autopilot.set_attitude_target(t, q, None, hover, 7)


def _enter_offboard_attitude(sim: Simulation) -> None:
    _stream(sim, _attitude_sender(sim, quat_from_euler(0.0, 0.0, 0.0)), 1.2)
    assert sim.autopilot.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED


# ----------------------------------------------------------------------------- modes and params
def test_px4_custom_mode_encoding_round_trips() -> None:
    # GIVEN PX4's main/sub mode numbers (docs/px4-protocol.md)
    assert FlightMode.POSCTL.px4_custom_mode == 3 << 16
    assert FlightMode.OFFBOARD.px4_custom_mode == 6 << 16
    assert FlightMode.AUTO_LOITER.px4_custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.AUTO_LAND.px4_custom_mode == (4 << 16) | (6 << 24)
    # THEN every mode decodes back from its custom_mode
    for mode in FlightMode:
        assert FlightMode.from_custom_mode(mode.px4_custom_mode) is mode
        assert FlightMode.from_px4(mode.px4_main_mode, mode.px4_sub_mode) is mode
    with pytest.raises(InputError, match="not supported"):
        FlightMode.from_px4(1, 0)  # MANUAL: no RC here
    assert FlightMode.from_px4(4, 4) is FlightMode.AUTO_MISSION
    with pytest.raises(InputError):
        FlightMode.from_px4(4, 8)  # AUTO.FOLLOW_TARGET


def test_params_as_dict_and_with_param() -> None:
    p = AutopilotParams()
    d = p.as_dict()
    assert d["COM_OF_LOSS_T"] == 1.0 and isinstance(d["COM_OF_LOSS_T"], float)
    assert d["COM_OBL_RC_ACT"] == 0 and isinstance(d["COM_OBL_RC_ACT"], int)
    assert "pos_loop_rate_hz" not in d  # simulator settings are not PX4 parameters
    assert all(len(name) <= 16 for name in d)  # MAVLink param_id length
    q = p.with_param("COM_OBL_RC_ACT", 4.0)
    assert q.COM_OBL_RC_ACT == 4 and p.COM_OBL_RC_ACT == 0
    assert p.with_param("MC_ROLL_P", 5).MC_ROLL_P == 5.0
    with pytest.raises(ConfigError, match="NO_SUCH"):
        p.with_param("NO_SUCH", 1.0)
    with pytest.raises(ConfigError, match="COM_OBL_RC_ACT"):
        p.with_param("COM_OBL_RC_ACT", 9)
    with pytest.raises(ConfigError, match="COM_OBL_RC_ACT"):
        p.with_param("COM_OBL_RC_ACT", 1.5)
    with pytest.raises(ConfigError, match="MC_ROLL_P"):
        AutopilotParams(MC_ROLL_P=math.nan)
    with pytest.raises(ConfigError, match="MC_ROLL_P"):
        p.with_param("MC_ROLL_P", "fast")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="MC_ROLL_P"):
        p.with_param("MC_ROLL_P", -1.0)
    with pytest.raises(ConfigError, match="MPC_THR_HOVER"):
        AutopilotParams(MPC_THR_HOVER=1.5)
    with pytest.raises(ConfigError, match="MPC_XY_VEL_I_ACC"):
        AutopilotParams(MPC_XY_VEL_I_ACC=-1.0)
    assert "deg/s" in AutopilotParams.describe("MC_ROLLRATE_MAX")


def test_allocation_model_matches_physics() -> None:
    # GIVEN the paper airframe: hover ≈ 500 rad/s ≈ thrust_norm 0.33 (INTERFACES.md)
    a = AllocationModel.from_airframe(Airframe())
    assert a.hover_thrust_norm == pytest.approx(0.327, abs=2e-3)
    # torque of a unit roll command: 4 rotors · (L/√2) · (T_max − T_min)
    k_f = Airframe().k_thrust
    dt = k_f * (OMEGA_MAX**2 - OMEGA_MIN**2)
    assert a.torque_per_command_n_m[0] == pytest.approx(4 * 0.117 / math.sqrt(2) * dt)


def test_esc_map_equals_physics_helper() -> None:
    # GIVEN a sagging battery WHEN the autopilot maps its rotor commands to speeds
    sim = _hover_sim()
    ap = sim.autopilot
    weak = TrueParams(battery_scale=0.9)
    omega = ap.update(sim.t_s, sim.state, sim.physics_dt_s, weak)
    # THEN it is exactly physics.rotor_commands_to_speeds
    ref = rotor_commands_to_speeds(ap.rotor_commands, Airframe(), weak)
    np.testing.assert_allclose(omega, ref, rtol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_mixer_signs_match_the_plant(axis: int) -> None:
    # GIVEN a positive differential command on one axis WHEN mixed (quad-X, PX4 motor order)
    ap = Autopilot()
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = 0.1
    _, omega, _ = _mix(0.5, cmd[0], cmd[1], cmd[2])
    # THEN the plant's own allocation sees a positive torque on that axis only (FRD)
    u = torque_inputs_from_rotor_speeds(omega, Airframe())
    torque = np.array([0.117 * u[1], 0.117 * u[2], u[3]])
    assert torque[axis] > 0.0
    others = np.delete(torque, axis)
    np.testing.assert_allclose(others, 0.0, atol=1e-12)
    assert u[0] == pytest.approx(4 * (ap.allocation.thrust_min_n + 0.5 * (
        ap.allocation.thrust_max_n - ap.allocation.thrust_min_n)), rel=1e-9)
    # and the torque per unit command is what the controllers assume
    assert torque[axis] == pytest.approx(0.1 * ap.allocation.torque_per_command_n_m[axis])


def test_mixer_keeps_attitude_authority_when_saturated() -> None:
    # GIVEN a roll demand far beyond what the rotors give at a high collective
    u, omega, thrust = _mix(0.9, 3.0, 0.0, 0.0)
    # THEN the collective is lowered to keep roll torque (airmode off: never raised) ...
    assert thrust < 0.9
    assert u.min() == pytest.approx(0.0) and u.max() == pytest.approx(1.0)
    assert torque_inputs_from_rotor_speeds(omega, Airframe())[1] > 0.0
    # ... and a huge demand at hover keeps the hover collective (centred, not cut to zero)
    assert _mix(0.33, 5.0, -5.0, 0.0)[2] == pytest.approx(0.33)


_MIXER = Mixer()


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    thrust=st.floats(0.0, 1.0),
    m_r=st.floats(-5.0, 5.0),
    m_p=st.floats(-5.0, 5.0),
    m_y=st.floats(-5.0, 5.0),
)
def test_mixer_output_always_in_limits(thrust: float, m_r: float, m_p: float, m_y: float) -> None:
    u, omega, collective = _mix(thrust, m_r, m_p, m_y, _MIXER)
    assert np.all(u >= 0.0) and np.all(u <= 1.0)
    assert np.all(omega >= OMEGA_MIN - 1e-9) and np.all(omega <= OMEGA_MAX + 1e-9)
    # the collective is never raised to make room (airmode off)
    assert collective <= thrust + 1e-12 or abs(m_y) > 0.0
    # roll and pitch keep their sign (direction of the torque is kept)
    tau = torque_inputs_from_rotor_speeds(omega, Airframe())
    if abs(m_r) > 1e-3 and thrust > 1e-3:
        assert np.sign(tau[1]) == np.sign(m_r) or abs(tau[1]) < 1e-9
    # unsaturated demands are mixed exactly (desaturation is sequential, as PX4's: roll/pitch
    # without yaw first, so both the roll/pitch mix and the full mix must fit)
    rp = thrust + np.array([-m_r + m_p, m_r - m_p, m_r + m_p, -m_r - m_p])
    ideal = rp + np.array([m_y, m_y, -m_y, -m_y])
    if min(ideal.min(), rp.min()) >= 0.0 and max(ideal.max(), rp.max()) <= 1.0:
        np.testing.assert_allclose(u, ideal, atol=1e-12)


# ----------------------------------------------------------------------------- commander rules
def test_offboard_denied_without_a_prior_stream() -> None:
    sim = _hover_sim()
    ap = sim.autopilot
    # GIVEN no setpoint at all THEN OFFBOARD is denied
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.DENIED
    send = _attitude_sender(sim, quat_from_euler(0.0, 0.0, 0.0))
    # GIVEN a stream that has run only 0.5 s THEN still denied (needs > 1 s)
    _stream(sim, send, 0.5)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.DENIED
    # GIVEN a 1 Hz stream for 3 s (not > 2 Hz) THEN denied
    for _ in range(3):
        send(sim.t_s)
        sim.advance(1.0)
    send(sim.t_s)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.DENIED
    # GIVEN a 20 Hz stream for 1.2 s that then stopped 0.6 s ago THEN denied
    _stream(sim, send, 1.2)
    sim.advance(0.6)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.DENIED
    assert ap.mode is FlightMode.AUTO_LOITER
    # GIVEN a live 20 Hz stream for 1.2 s THEN accepted
    _stream(sim, send, 1.2)
    assert ap.offboard_stream_ok
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED
    assert ap.mode is FlightMode.OFFBOARD


@pytest.mark.parametrize(
    ("action", "expected"),
    [(0, FlightMode.POSCTL), (4, FlightMode.AUTO_LAND), (5, FlightMode.AUTO_LOITER),
     (3, FlightMode.AUTO_RTL)],
)
def test_stream_loss_triggers_failsafe_after_com_of_loss_t(
    action: int, expected: FlightMode
) -> None:
    params = AutopilotParams(COM_OBL_RC_ACT=action, COM_OF_LOSS_T=1.0)
    sim = _hover_sim(autopilot_params=params)
    ap = sim.autopilot
    _enter_offboard_attitude(sim)
    _stream(sim, _attitude_sender(sim, quat_from_euler(0.0, 0.0, 0.0)), 1.0)
    t_last = ap.offboard_setpoint.t_s  # type: ignore[union-attr]
    # WHEN the stream stops THEN OFFBOARD holds until COM_OF_LOSS_T ...
    sim.advance(t_last + 0.95 - sim.t_s)
    assert ap.mode is FlightMode.OFFBOARD and ap.failsafe is None
    # ... and the failsafe runs right after it (commander at 250 Hz)
    sim.advance(0.06 + 0.01)
    assert ap.failsafe == "offboard_loss"
    assert ap.mode is expected
    # THEN the vehicle stays under control: still flying, level
    sim.advance(1.0)
    x = sim.state
    assert ap.armed and abs(x[6]) < 0.2 and abs(x[7]) < 0.2


def test_disarm_denied_in_air_unless_forced() -> None:
    sim = _hover_sim()
    ap = sim.autopilot
    assert ap.in_air and ap.landed_state is MavLandedState.IN_AIR
    assert ap.disarm(sim.t_s) is MavResult.DENIED
    assert ap.armed
    assert ap.disarm(sim.t_s, force=True) is MavResult.ACCEPTED
    assert not ap.armed
    # a disarmed vehicle falls and the land detector sees it land
    assert sim.advance_until(lambda s: s.autopilot.landed_state is MavLandedState.ON_GROUND, 5.0)


def test_arming_rules() -> None:
    sim = Simulation()
    ap = sim.autopilot
    sim.advance(0.05)
    # GIVEN OFFBOARD cannot even be selected without setpoints; LAND mode forbids arming
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.DENIED
    assert ap.land(sim.t_s) is MavResult.ACCEPTED
    assert ap.arm(sim.t_s) is MavResult.DENIED
    assert ap.set_mode(sim.t_s, FlightMode.POSCTL) is MavResult.ACCEPTED
    assert ap.return_to_launch(sim.t_s) is MavResult.DENIED  # not armed
    assert ap.arm(sim.t_s) is MavResult.ACCEPTED
    assert ap.home_ned_m == pytest.approx((0.0, 0.0, 0.0))
    # armed on the ground and idle: rotors at ω_min
    sim.advance(0.5)
    np.testing.assert_allclose(ap.omega_cmd_rad_s, OMEGA_MIN)
    assert ap.landed_state is MavLandedState.ON_GROUND
    # GIVEN no take-off THEN auto-disarm after COM_DISARM_PRFLT (10 s)
    sim.advance(10.0)
    assert not ap.armed


def test_takeoff_land_and_auto_disarm() -> None:
    sim = Simulation()
    ap = sim.autopilot
    sim.advance(0.05)
    # GIVEN take-off selected while disarmed THEN it starts at arming (as PX4)
    assert ap.takeoff(sim.t_s, 2.0) is MavResult.ACCEPTED
    assert ap.mode is FlightMode.AUTO_TAKEOFF and not ap.armed
    assert ap.arm(sim.t_s) is MavResult.ACCEPTED
    assert ap.landed_state is MavLandedState.TAKEOFF
    assert sim.advance_until(lambda s: s.mode is FlightMode.AUTO_LOITER, 10.0)
    assert ap.landed_state is MavLandedState.IN_AIR
    sim.advance(1.0)
    assert sim.state[2] == pytest.approx(-2.0, abs=0.1)  # NED: 2 m above home
    # WHEN landing THEN it descends, detects the landing and disarms after COM_DISARM_LAND
    assert ap.land(sim.t_s) is MavResult.ACCEPTED
    sim.advance(0.5)
    assert ap.landed_state is MavLandedState.LANDING
    assert sim.state[5] == pytest.approx(AutopilotParams().MPC_LAND_SPEED, abs=0.15)
    assert sim.advance_until(lambda s: s.autopilot.landed_state is MavLandedState.ON_GROUND, 8.0)
    t_landed = sim.t_s
    assert ap.armed
    assert sim.advance_until(lambda s: not s.armed, 3.0)
    assert sim.t_s - t_landed == pytest.approx(2.0, abs=0.1)
    assert ap.mode is FlightMode.AUTO_LOITER  # re-armable after an auto-disarm
    assert np.hypot(*sim.state[:2]) < 0.3


def test_return_to_launch_goes_home_and_lands() -> None:
    # GIVEN a vehicle hovering 4 m north, 3 m east of home, 2 m up
    x0 = np.zeros(16)
    x0[:3] = (4.0, 3.0, -2.0)
    x0[12:] = 500.0
    sim = Simulation(x0=x0)
    sim.reset(x0, in_air=True)
    ap = sim.autopilot
    assert ap.home_ned_m == (4.0, 3.0, 0.0)  # default: right below
    ap.reset(sim.t_s, x0, in_air=True, home_ned_m=(0.0, 0.0, 0.0))
    assert ap.home_ned_m == (0.0, 0.0, 0.0)
    ap.set_params(AutopilotParams(RTL_RETURN_ALT=3.0))
    assert ap.return_to_launch(sim.t_s) is MavResult.ACCEPTED
    # THEN it climbs to RTL_RETURN_ALT first
    sim.advance(2.0)
    assert sim.state[2] < -2.7
    assert sim.advance_until(lambda s: not s.armed, 25.0)
    assert np.hypot(*sim.state[:2]) < 0.5
    assert sim.on_ground


# ----------------------------------------------------------------------------- controllers
@pytest.mark.parametrize("axis", [0, 1])
def test_attitude_step_settles_within_half_a_second(axis: int) -> None:
    sim = _hover_sim()
    _enter_offboard_attitude(sim)
    step = math.radians(10.0)
    angles = [0.0, 0.0, 0.0]
    angles[axis] = step
    send = _attitude_sender(sim, quat_from_euler(*angles))
    t0 = sim.t_s
    ts, ys = [], []
    n = round(1.2 / sim.physics_dt_s)
    for k in range(n):
        if k % 20 == 0:
            send(sim.t_s)
        x = sim.step()
        ts.append(sim.t_s - t0)
        ys.append(x[6 + axis])
    t, y = np.array(ts), np.array(ys)
    overshoot = (y.max() - step) / step
    outside = np.nonzero(np.abs(y - step) > 0.05 * step)[0]
    settle_s = t[outside[-1]] if outside.size else 0.0
    assert overshoot < 0.20
    assert settle_s < 0.5
    other = 1 - axis
    assert np.abs(np.array(ys)).max() <= step * 1.2
    assert abs(sim.state[6 + other]) < math.radians(1.0)


def test_yaw_step_settles() -> None:
    sim = _hover_sim()
    _enter_offboard_attitude(sim)
    send = _attitude_sender(sim, quat_from_euler(0.0, 0.0, math.radians(30.0)))
    _stream(sim, send, 2.5)
    assert sim.state[8] == pytest.approx(math.radians(30.0), abs=math.radians(1.5))


def test_position_hold_in_2_m_s_wind_stays_within_0_3_m() -> None:
    # GIVEN a 2 m/s wind with gusts that blows in over 1 s
    wind = Wind(mean_ned_m_s=(2.0 * math.cos(0.6), 2.0 * math.sin(0.6), 0.0),
                gust_rms_m_s=(0.3, 0.3, 0.1), start_s=1.0, ramp_s=1.0)
    sim = _hover_sim(scenario=Scenario("wind2", wind=wind, seed=3))
    p0 = sim.state[:3].copy()
    worst = 0.0
    for _ in range(150):
        sim.advance(0.1)
        worst = max(worst, float(np.linalg.norm(sim.state[:3] - p0)))
    assert worst < 0.3
    # the wind was real: the vehicle leans into it
    assert abs(sim.state[6]) + abs(sim.state[7]) > math.radians(2.0)


def test_ned_signs_of_position_control() -> None:
    # GIVEN a target 2 m north and 1 m east WHEN flying to it
    sim = _hover_sim()
    ap = sim.autopilot
    p0 = sim.state[:3].copy()
    target = p0 + np.array([2.0, 1.0, -1.0])
    send = lambda t: ap.set_position_target_ned(t, target)  # noqa: E731
    _stream(sim, send, 1.2)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED
    _stream(sim, send, 0.3)
    # THEN it pitches nose down (θ < 0) to go north and rolls right (φ > 0) to go east
    x = sim.state
    assert x[7] < -math.radians(3.0)
    assert x[6] > math.radians(1.0)
    _stream(sim, send, 4.0)
    assert np.linalg.norm(sim.state[:3] - target) < 0.1
    pt = ap.position_target
    assert pt is not None and pt.pos_ned_m == pytest.approx(tuple(target))


def test_velocity_and_rates_setpoints() -> None:
    sim = _hover_sim()
    ap = sim.autopilot
    # velocity only: 1 m/s east, holding altitude loosely
    send = lambda t: ap.set_position_target_ned(t, None, (0.0, 1.0, 0.0))  # noqa: E731
    _stream(sim, send, 1.2)
    ap.set_mode(sim.t_s, FlightMode.OFFBOARD)
    _stream(sim, send, 4.0)
    assert sim.state[4] == pytest.approx(1.0, abs=0.1)
    # body rates: a yaw rate of 0.5 rad/s with hover thrust
    hover = ap.allocation.hover_thrust_norm
    send_r = lambda t: ap.set_attitude_target(t, None, (0.0, 0.0, 0.5), hover, 128)  # noqa: E731
    _stream(sim, send_r, 2.0)
    assert sim.body_rates_frd_rad_s[2] == pytest.approx(0.5, abs=0.05)
    assert ap.attitude_target.type_mask & 128


def test_torque_interface_bypasses_inner_loops() -> None:
    sim = _hover_sim()
    ap = sim.autopilot
    w = Airframe().mass_kg * Airframe().gravity_m_s2
    u = np.array([w, 0.0, 0.0, 0.0])
    # outside OFFBOARD the actuator target is ignored
    ap.set_actuator_target(sim.t_s, u * 2.0)
    sim.advance(0.1)
    assert ap.mode is FlightMode.AUTO_LOITER
    _stream(sim, lambda t: ap.set_actuator_target(t, u), 1.2)
    assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED
    sim.advance(0.02)
    np.testing.assert_allclose(ap.omega_cmd_rad_s, 500.0, rtol=1e-6)  # hover speed by design
    # a roll torque U2 > 0 rolls right (FRD)
    _stream(sim, lambda t: ap.set_actuator_target(t, u + np.array([0.0, 0.02, 0.0, 0.0])), 0.3)
    assert sim.state[9] > 0.0


def test_rotor_speeds_never_leave_limits() -> None:
    # GIVEN aggressive flight: take-off, big position jumps, violent rate demands
    sim = Simulation()
    ap = sim.autopilot
    sim.advance(0.02)
    ap.arm(sim.t_s)
    ap.takeoff(sim.t_s, 3.0)
    cmds, speeds = [], []

    def fly(seconds: float, send: Callable[[float], None] | None = None) -> None:
        for k in range(round(seconds / sim.physics_dt_s)):
            if send is not None and k % 50 == 0:
                send(sim.t_s)
            x = sim.step()
            if ap.armed:
                cmds.append(ap.omega_cmd_rad_s)
            speeds.append(x[12:16])

    fly(4.0)
    p0 = sim.state[:3].copy()
    for jump in ([8.0, 0.0, 0.0], [0.0, -8.0, -4.0], [-8.0, 8.0, 3.0]):
        target = p0 + np.array(jump)

        def send(t: float, tg: np.ndarray = target) -> None:
            ap.set_position_target_ned(t, tg)

        fly(2.5, send)
        if ap.mode is not FlightMode.OFFBOARD:
            assert ap.set_mode(sim.t_s, FlightMode.OFFBOARD) is MavResult.ACCEPTED
    fly(1.0, lambda t: ap.set_attitude_target(t, None, (20.0, -20.0, 10.0), 0.95, 128))
    fly(0.5, lambda t: ap.set_attitude_target(t, None, (-20.0, 20.0, -10.0), 0.02, 128))
    c, s = np.array(cmds), np.array(speeds)
    # THEN every command and every rotor speed stays in [110, 860] rad/s (paper Sec. 4)
    assert c.min() >= OMEGA_MIN - 1e-9 and c.max() <= OMEGA_MAX + 1e-9
    assert s.min() >= OMEGA_MIN - 1e-9 and s.max() <= OMEGA_MAX + 1e-9
    assert c.max() > 0.98 * OMEGA_MAX and c.min() < OMEGA_MIN + 1.0  # limits were reached


# ----------------------------------------------------------------------------- bad input
def test_bad_input_raises_input_error() -> None:
    ap = Autopilot()
    x = np.zeros(16)
    x[12:] = OMEGA_MIN
    bad_x = x.copy()
    bad_x[3] = math.nan
    with pytest.raises(InputError, match="x16"):
        ap.update(0.0, bad_x, 1e-3)
    with pytest.raises(InputError, match="x16"):
        ap.update(0.0, np.zeros(12), 1e-3)
    bad_x = x.copy()
    bad_x[0], bad_x[1] = math.inf, -math.inf
    with pytest.raises(InputError, match="x16"):
        ap.update(0.0, bad_x, 1e-3)
    with pytest.raises(InputError, match="x16"):
        ap.update(0.0, list(bad_x), 1e-3)
    with pytest.raises(InputError, match="dt_s"):
        ap.update(0.0, x, 0.0)
    with pytest.raises(InputError, match="t_s"):
        ap.arm(math.inf)
    q = quat_from_euler(0.0, 0.0, 0.0)
    with pytest.raises(InputError, match="thrust_norm"):
        ap.set_attitude_target(0.0, q, None, 1.5, 7)
    with pytest.raises(InputError, match="thrust_norm"):
        ap.set_attitude_target(0.0, q, None, math.nan, 7)
    with pytest.raises(InputError, match="q_wxyz"):
        ap.set_attitude_target(0.0, [0.1, 0.0, 0.0, 0.0], None, 0.3, 7)
    with pytest.raises(InputError, match="q_wxyz"):
        ap.set_attitude_target(0.0, [math.nan, 0.0, 0.0, 0.0], None, 0.3, 7)
    with pytest.raises(InputError, match="type_mask"):
        ap.set_attitude_target(0.0, q, None, 0.3, 128 | 7)
    with pytest.raises(InputError, match="body_rates"):
        ap.set_attitude_target(0.0, None, (math.inf, 0.0, 0.0), 0.3, 128)
    with pytest.raises(InputError, match="pos_ned_m"):
        ap.set_position_target_ned(0.0, (math.nan, 0.0, 0.0))
    with pytest.raises(InputError, match="vel_ned_m_s"):
        ap.set_position_target_ned(0.0, None, (0.0, 0.0))
    with pytest.raises(InputError, match="all ignored"):
        ap.set_position_target_ned(0.0)
    with pytest.raises(InputError, match="yaw_rad"):
        ap.set_position_target_ned(0.0, (0.0, 0.0, -1.0), yaw_rad=math.nan)
    with pytest.raises(InputError, match="u_torque"):
        ap.set_actuator_target(0.0, (-1.0, 0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="u_torque"):
        ap.set_actuator_target(0.0, (0.5, math.nan, 0.0, 0.0))
    with pytest.raises(InputError, match="alt_m"):
        ap.takeoff(0.0, -3.0)
    with pytest.raises(InputError, match="mode"):
        ap.set_mode(0.0, "ACRO")
    # nothing of that changed the vehicle
    assert not ap.armed and ap.mode is FlightMode.POSCTL and ap.offboard_setpoint is None
