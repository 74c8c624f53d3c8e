"""The configuration of the LCM link to a Panda (drake-franka-driver's defaults).

The defaults follow RobotLocomotion/drake-franka-driver (BSD-3): its command and status
channels ``PANDA_COMMAND`` and ``PANDA_STATUS``, and its ``--expire_sec`` of 0.1 s, after which
the driver drops a command whose ``utime`` is older against the wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass

#: A loopback UDP multicast URL: LCM's default group and port, packets that never leave the
#: host (ttl=0).
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"


@dataclass
class PandaLcmConfig:
    """How the controller talks to a Panda over LCM.

    Attributes:
        lcm_url: the LCM URL (``udpm://...`` for a driver in another process or host,
            ``memq://`` for one in this process).
        command_channel: the channel of ``lcmt_panda_command`` (controller -> driver).
        status_channel: the channel of ``lcmt_panda_status`` (driver -> controller).
        ft_channel: a channel of ``lcmt_force_torque`` to take the wrench from, or None: the
            wrench then comes from the status's external torque.
        status_timeout_s: a status older than this (wall clock, s) stops commanding for good
            and raises the ``status_fault`` flag.
        command_period_s: the period of the commands (s): 1 kHz, as the driver forwards each
            position command to libfranka without interpolation.
        joint_limit_margin_rad: every command stays this far inside the Panda's joint limits.
        velocity_scale: every command moves at most ``velocity_scale * V_MAX * period`` from the
            previous one (joint velocity limits, robot/panda_params.py).
        first_status_timeout_s: how long to wait for the first status before giving up (s).
        hold_s: on a stop (Ctrl-C, the end of a run) the last command is sent this long, then
            commanding stops (s).
        loop_delay_s: the link's delay the controller compensates (s;
            ``MpicPfController(measurement_delay=...)``, docs/architecture.md §2.1): a status's
            age when the controller reads it plus a command's delay to the robot. Default 2 ms,
            one 1 kHz tick each way, as measured against the simulated driver in process
            (``memq://``). On a robot add the driver's own delays (its 30 Hz low-pass of
            position commands, the network) as measured there.
        wrench_delay_s: how much older the wrench is than the status's joint state (s): the
            group delay of the filter of the wrench's source (``MpicPfController(
            wrench_delay=...)``). None: that of the cell model's estimator
            (``StationConfig.estimator``: ``h / (K_O h)`` of the momentum observer that gives
            the simulated driver's external torque, 10 ms by default; with ``ft_channel`` the
            F/T low-pass's ``h / alpha``). On a robot, Franka's filter of
            ``tau_ext_hat_filtered`` (or the F/T sensor's) as measured there.
    """

    lcm_url: str = DEFAULT_LCM_URL
    command_channel: str = "PANDA_COMMAND"
    status_channel: str = "PANDA_STATUS"
    ft_channel: str | None = None
    status_timeout_s: float = 0.05
    command_period_s: float = 1e-3
    joint_limit_margin_rad: float = 0.01
    velocity_scale: float = 0.9
    first_status_timeout_s: float = 5.0
    hold_s: float = 0.2
    loop_delay_s: float = 2e-3
    wrench_delay_s: float | None = None

    def __post_init__(self):
        for name in ("status_timeout_s", "command_period_s", "first_status_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PandaLcmConfig: {name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.velocity_scale <= 1.0:
            raise ValueError(f"PandaLcmConfig: velocity_scale must be in (0, 1], got "
                             f"{self.velocity_scale}")
        if not self.loop_delay_s >= 0 or not (self.wrench_delay_s is None
                                              or self.wrench_delay_s >= 0):
            raise ValueError("PandaLcmConfig: loop_delay_s and wrench_delay_s must be >= 0")
        if self.joint_limit_margin_rad < 0 or self.hold_s < 0:
            raise ValueError("PandaLcmConfig: joint_limit_margin_rad and hold_s must be >= 0")
