"""``mpic-drake sim-driver``: serve the simulated station over LCM like drake-franka-driver.

The station (a showcase's, ``--showcase NAME``, or a station YAML, ``--station FILE``; default
the peg-in-hole showcase's) runs at real-time rate 1; it takes ``lcmt_panda_command`` position
commands on PANDA_COMMAND and publishes ``lcmt_panda_status`` on PANDA_STATUS at 1 kHz, with the
wall clock's ``utime``, dropping commands older than ``--expire-sec``. Its robot compensates
gravity itself and reports the external torque in Franka's sign (mpic_drake/hardware/
sim_driver.py). A controller drives it with ``mpic-drake run TASK --lcm URL`` or
``mpic-drake demo NAME --lcm URL``. It runs until Ctrl-C (or ``--duration``).

Exit status: 0 when stopped, 2 on bad input.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mpic_drake.cli.arguments import fail

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"  # = mpic_drake.hardware.config.DEFAULT_LCM_URL


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``mpic-drake sim-driver``."""
    parser.add_argument("--lcm", default=DEFAULT_URL, metavar="URL",
                        help="LCM URL (default %(default)s: loopback UDP multicast)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--showcase", default=None, metavar="NAME",
                       help="serve this showcase's station (peg-in-hole, snap-ethernet, "
                            "snap-audio; default peg-in-hole)")
    where.add_argument("--station", type=Path, default=None, metavar="FILE",
                       help="serve the station of this YAML file")
    parser.add_argument("--expire-sec", type=float, default=0.1, metavar="S",
                        help="drop commands older than this (wall clock; default %(default)s)")
    parser.add_argument("--ft-channel", default=None, metavar="CHANNEL",
                        help="also publish the station's F/T estimate (lcmt_force_torque)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after this long (simulated s; default: until Ctrl-C)")


def run(args) -> int:
    """Serves the station until stopped and prints the command statistics."""
    from mpic_drake.execution.showcases import showcase
    from mpic_drake.hardware.config import PandaLcmConfig
    from mpic_drake.hardware.sim_driver import serve
    from mpic_drake.station.build import StationConfig, load_station_config

    try:
        if args.station is not None:
            config = load_station_config(args.station)
        else:
            config = StationConfig(tool=showcase(args.showcase or "peg-in-hole").tool)
        if not args.expire_sec > 0:
            raise ValueError(f"--expire-sec must be > 0, got {args.expire_sec}")
        lcm_config = PandaLcmConfig(lcm_url=args.lcm, ft_channel=args.ft_channel)
        stats = serve(config, lcm_config, args.expire_sec, args.duration)
    except (ValueError, FileNotFoundError) as e:
        return fail("sim-driver", f"error: {e}")
    latency = stats["latency_mean_ms"]
    print(f"sim-driver: stopped after {stats['sim_time_s']:.1f} s simulated "
          f"({stats['wall_time_s']:.1f} s wall); commands taken {stats['taken']}, expired "
          f"{stats['expired']}, refused {stats['refused']}"
          + (f"; latency mean {latency:.2f} ms, max {stats['latency_max_ms']:.2f} ms"
             if latency is not None else ""), flush=True)
    return 0
