"""The robot over LCM, in process (``memq://``): the safety rules of the command sender, the
simulated driver's refusals, the external torque's sign, and a press on the board read through
the external-torque path (mpic_drake/hardware, docs/architecture.md §2.1)."""

import time

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from mpic_drake.hardware import franka
from mpic_drake.hardware.command import COMMANDING, STATUS_FAULT, STOPPED
from mpic_drake.hardware.config import DEFAULT_LCM_URL, PandaLcmConfig
from mpic_drake.hardware.interface import make_panda_lcm_interface
from mpic_drake.hardware.sim_driver import add_simulated_driver
from mpic_drake.robot import panda_params as pp
from mpic_drake.station.build import StationConfig, make_station

Q0 = np.asarray(StationConfig().q0, dtype=float)


@pytest.fixture(scope="module")
def station():
    return make_station(StationConfig(tool="peg"))


def _status(q, utime=None) -> lcmt_panda_status:
    msg = lcmt_panda_status()
    msg.utime = franka.wall_utime() if utime is None else utime
    msg.num_joints = 7
    msg.joint_position = list(map(float, q))
    msg.joint_velocity = [0.0] * 7
    for name in ("joint_position_desired", "joint_velocity_desired",
                 "joint_acceleration_desired", "joint_torque", "joint_torque_desired",
                 "joint_torque_external"):
        setattr(msg, name, [0.0] * 7)
    msg.control_mode = franka.CONTROL_MODE_POSITION
    return msg


class _Bench:
    """The interface alone on memq, driven by a constant (or given) desired state, with the
    commands it sends recorded (wall time of arrival, message)."""

    def __init__(self, station, desired, config=None):
        self.lcm = DrakeLcm("memq://")
        self.config = config or PandaLcmConfig(lcm_url="memq://")
        self.hw = make_panda_lcm_interface(station, self.config, self.lcm)
        builder = DiagramBuilder()
        st = builder.AddSystem(self.hw.diagram)
        source = builder.AddSystem(ConstantVectorSource(np.asarray(desired, dtype=float)))
        builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.commands: list[tuple[float, lcmt_panda_command]] = []
        self.lcm.Subscribe(self.config.command_channel, lambda data: self.commands.append(
            (time.time(), lcmt_panda_command.decode(data))))
        self.simulator.Initialize()

    def step(self, seconds: float, status_q=None) -> None:
        """Advances ``seconds`` 1 ms at a time (at about real time), publishing a status of
        ``status_q`` before each step unless it is None."""
        t_end = self.context.get_time() + seconds
        while self.context.get_time() < t_end - 1e-9:
            if status_q is not None:
                self.lcm.Publish(self.config.status_channel, _status(status_q).encode())
            self.simulator.AdvanceTo(self.context.get_time() + 1e-3)
            self.lcm.HandleSubscriptions(0)
            time.sleep(1e-3)

    def output(self, name: str) -> np.ndarray:
        return self.hw.port(name).Eval(self.diagram.GetSubsystemContext(self.hw.diagram,
                                                                        self.context))

    def mode(self) -> float:
        return self.hw.sender.mode(self.hw.sender.GetMyContextFromRoot(self.context))


def test_franka_external_torque_has_the_opposite_sign_to_drake_in_one_place():
    tau = np.arange(1.0, 8.0)
    assert franka.FRANKA_EXTERNAL_TORQUE_SIGN == -1.0
    np.testing.assert_array_equal(franka.external_torque_to_franka(tau), -tau)
    np.testing.assert_array_equal(
        franka.external_torque_from_franka(franka.external_torque_to_franka(tau)), tau)


def test_the_cli_default_url_is_the_hardware_default():
    from mpic_drake.cli import run, sim_driver

    assert run.LCM_DEFAULT_URL == sim_driver.DEFAULT_URL == DEFAULT_LCM_URL


def test_no_command_before_the_first_status_then_the_measured_position_on_the_wall_clock(
        station):
    q_measured = Q0 + 0.01
    bench = _Bench(station, np.concatenate([Q0 + 0.2, np.zeros(7)]))
    bench.step(0.05)
    assert bench.commands == [] and bench.mode() == 0.0
    assert bench.output("commanding")[0] == 0.0
    wall0 = franka.wall_utime()
    bench.step(0.02, status_q=q_measured)
    wall1 = franka.wall_utime()
    assert bench.commands, "no command after the statuses"
    first = bench.commands[0][1]
    np.testing.assert_allclose(first.joint_position, q_measured, atol=1e-12)
    assert first.control_mode_expected == franka.CONTROL_MODE_POSITION
    assert first.num_joint_velocity == 0 and first.num_joint_torque == 0
    for arrival, msg in bench.commands:
        assert wall0 <= msg.utime <= wall1
        assert abs(arrival * 1e6 - msg.utime) < 5e4  # stamped when sent, not in context time
    assert bench.output("commanding")[0] == 1.0 and bench.mode() == COMMANDING


def test_commands_stay_inside_the_joint_and_velocity_limits(station):
    config = PandaLcmConfig(lcm_url="memq://")
    far = np.concatenate([pp.Q_MAX + 1.0, np.zeros(7)])
    bench = _Bench(station, far, config)
    bench.step(0.1, status_q=Q0)
    q = np.array([msg.joint_position for _, msg in bench.commands])
    assert len(q) > 50
    assert np.all(q <= pp.Q_MAX - config.joint_limit_margin_rad + 1e-12)
    assert np.all(q >= pp.Q_MIN + config.joint_limit_margin_rad - 1e-12)
    step = np.abs(np.diff(q, axis=0))
    assert np.all(step <= config.velocity_scale * pp.V_MAX * config.command_period_s + 1e-12)
    assert np.all(np.isfinite(q))


def test_a_desired_position_that_is_not_finite_holds_the_last_command(station):
    bench = _Bench(station, np.full(14, np.nan))
    bench.step(0.03, status_q=Q0)
    q = np.array([msg.joint_position for _, msg in bench.commands])
    assert len(q) > 10 and np.all(np.isfinite(q))
    np.testing.assert_allclose(q, np.broadcast_to(Q0, q.shape), atol=1e-12)


def test_a_status_stream_that_stops_stops_commanding_within_the_timeout(station):
    config = PandaLcmConfig(lcm_url="memq://", status_timeout_s=0.05)
    bench = _Bench(station, np.concatenate([Q0, np.zeros(7)]), config)
    bench.step(0.05, status_q=Q0)
    assert bench.mode() == COMMANDING
    last_status = time.time()
    bench.step(0.3)  # no more statuses
    assert bench.mode() == STATUS_FAULT
    assert bench.output("status_fault")[0] == 1.0 and bench.output("commanding")[0] == 0.0
    last_command = bench.commands[-1][0]
    # Stopped within the timeout, less than two ticks (and the test's own 1 ms sleeps) later.
    assert last_command - last_status < config.status_timeout_s + 0.01, (
        last_command - last_status)
    # Latched: statuses that come back do not restart the commands.
    n = len(bench.commands)
    bench.step(0.02, status_q=Q0)
    assert len(bench.commands) == n


def test_hold_and_stop_sends_the_last_command_then_nothing(station):
    config = PandaLcmConfig(lcm_url="memq://", hold_s=0.05)
    bench = _Bench(station, np.concatenate([Q0, np.zeros(7)]), config)
    bench.step(0.02, status_q=Q0)
    n = len(bench.commands)
    bench.hw.hold_and_stop(bench.context)
    bench.lcm.HandleSubscriptions(0)
    held = bench.commands[n:]
    assert len(held) >= 10
    np.testing.assert_allclose([m.joint_position for _, m in held],
                               np.broadcast_to(Q0, (len(held), 7)), atol=1e-12)
    assert bench.mode() == STOPPED
    n = len(bench.commands)
    bench.step(0.02, status_q=Q0)
    assert len(bench.commands) == n


def _driver_bench(station_config, desired_source_factory, ft_channel=None):
    """The in-process driver with the interface in one Diagram."""
    lcm = DrakeLcm("memq://")
    station = make_station(station_config)
    config = PandaLcmConfig(lcm_url="memq://", ft_channel=ft_channel)
    hw = make_panda_lcm_interface(station, config, lcm)
    builder = DiagramBuilder()
    st = builder.AddSystem(hw.diagram)
    driver = add_simulated_driver(builder, station.config, lcm, config)
    source = builder.AddSystem(desired_source_factory(station))
    builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    driver.station.set_initial_state(context)
    simulator.Initialize()
    return diagram, simulator, context, hw, driver, lcm


def test_the_simulated_driver_drops_expired_commands_and_refuses_velocities():
    def hold(station):
        return ConstantVectorSource(np.concatenate([Q0, np.zeros(7)]))

    diagram, simulator, context, hw, driver, lcm = _driver_bench(StationConfig(tool="peg"), hold)
    simulator.AdvanceTo(0.02)
    base = driver.statistics(context)
    old = franka.position_command(Q0 + 0.1, franka.wall_utime() - 200_000)  # 0.2 s old
    lcm.Publish("PANDA_COMMAND", old.encode())
    simulator.AdvanceTo(0.025)
    assert driver.statistics(context)["expired"] == base["expired"] + 1
    bad = franka.position_command(Q0, franka.wall_utime())
    bad.num_joint_velocity, bad.joint_velocity = 7, [0.0] * 7
    lcm.Publish("PANDA_COMMAND", bad.encode())
    simulator.AdvanceTo(0.03)
    stats = driver.statistics(context)
    assert stats["refused"] == base["refused"] + 1
    assert "no velocity" in driver.receiver.last_refusal
    assert stats["taken"] > 0 and stats["latency_max_ms"] < 100.0


@pytest.mark.parametrize("ft_channel", [None, "PANDA_FT"], ids=["external_torque", "ft_channel"])
def test_pressing_the_board_reads_fz_negative_over_lcm(ft_channel):
    from mpic_drake.robot.ik import solve_tcp_ik

    def press(station):
        kin = station.kinematics()
        p_E = station.feature_pose(station.feature).translation()
        beside = p_E + np.array([0.03, 0.0, 0.0])  # the board's surface beside the hole
        q_above = solve_tcp_ik(kin, beside + [0.0, 0.0, 0.03], q_seed=Q0)
        q_press = solve_tcp_ik(kin, beside + [0.0, 0.0, -0.003], q_seed=q_above)
        traj = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
            [0.0, 1.0, 1.8, 3.0], np.column_stack([Q0, q_above, q_press, q_press]),
            np.zeros(7), np.zeros(7))
        return TrajectorySource(traj, output_derivative_order=1)

    diagram, simulator, context, hw, driver, _ = _driver_bench(StationConfig(tool="peg"), press,
                                                               ft_channel)
    simulator.AdvanceTo(2.6)
    sub = diagram.GetSubsystemContext(hw.diagram, context)
    wrench = hw.port("wrench_estimate").Eval(sub)
    truth = driver.station_system.GetOutputPort("true_contact_wrench").Eval(
        diagram.GetSubsystemContext(driver.station_system, context))
    assert truth[2] < -2.0, truth  # the tool does press on the board
    assert wrench[2] < -2.0, wrench  # and the estimate over LCM says so, with its sign
    assert wrench[2] == pytest.approx(truth[2], rel=0.15)
    assert hw.port("status_fault").Eval(sub)[0] == 0.0


def test_the_command_line_has_sim_driver_and_run_and_demo_over_lcm():
    from mpic_drake.cli.main import build_parser

    parser = build_parser()
    args = parser.parse_args(["sim-driver", "--showcase", "snap-audio", "--expire-sec", "0.05"])
    assert args.lcm == DEFAULT_LCM_URL and args.showcase == "snap-audio"
    assert args.expire_sec == 0.05
    assert parser.parse_args(["run", "t.yaml", "--lcm"]).lcm == DEFAULT_LCM_URL
    assert parser.parse_args(["run", "t.yaml"]).lcm is None
    assert parser.parse_args(["demo", "peg-in-hole", "--lcm", "memq://"]).lcm == "memq://"


def test_a_controller_held_up_is_not_taken_for_a_stale_robot_for_one_tick_only(station):
    config = PandaLcmConfig(lcm_url="memq://", status_timeout_s=0.05)
    bench = _Bench(station, np.concatenate([Q0, np.zeros(7)]), config)
    bench.step(0.02, status_q=Q0)
    # Held up for longer than the timeout (a long solve), statuses queued meanwhile: one
    # arrives before the next tick, as the driver kept sending.
    time.sleep(0.06)
    bench.step(0.005, status_q=Q0)
    assert bench.mode() == COMMANDING
    # Held up again, now with no status since: the late tick is given grace ...
    time.sleep(0.06)
    bench.simulator.AdvanceTo(bench.context.get_time() + 1e-3)
    assert bench.mode() == COMMANDING
    # ... and the next tick, on time, finds the status too old.
    bench.simulator.AdvanceTo(bench.context.get_time() + 1e-3)
    assert bench.mode() == STATUS_FAULT
