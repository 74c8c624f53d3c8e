"""The robot over LCM in a run's Diagram (``RunOptions.lcm``, execution/closed_loop.py)."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.lcm import DrakeLcm

from mpic_drake.hardware.config import PandaLcmConfig
from mpic_drake.hardware.interface import make_panda_lcm_interface, wait_for_first_status
from mpic_drake.hardware.sim_driver import add_simulated_driver

#: The URL scheme of LCM's in-process queue: no other process can serve it.
IN_PROCESS_SCHEME = "memq://"


def add_robot_over_lcm(builder, station, url: str, lcm_config: PandaLcmConfig | None = None):
    """Adds the robot's LCM interface (named ``panda_lcm``) to ``builder`` in the station's
    place; on a ``memq://`` URL also the simulated driver of ``station``'s config (its world:
    the board where the run's options put it).

    Args:
        builder: the run's DiagramBuilder.
        station: the station that models the cell (:func:`make_panda_lcm_interface`).
        url: the LCM URL.
        lcm_config: the link's settings (default ``PandaLcmConfig()``); its URL becomes ``url``.

    Returns:
        (the added interface Diagram, the :class:`~mpic_drake.hardware.interface.
        PandaLcmInterface`, the in-process :class:`~mpic_drake.hardware.sim_driver.
        SimulatedDriver` or None, the robot's initial configuration q0 (7): the first status's
        position, or on ``memq://`` the station config's ``q0``).

    Raises:
        TimeoutError: no status from the robot (:func:`wait_for_first_status`).
    """
    config = dataclasses.replace(lcm_config or PandaLcmConfig(), lcm_url=url)
    lcm = DrakeLcm(url)
    in_process = url.startswith(IN_PROCESS_SCHEME)
    q0 = (np.asarray(station.config.q0, dtype=float) if in_process
          else wait_for_first_status(lcm, config))
    hardware = make_panda_lcm_interface(station, config, lcm, q_initial=q0,
                                        wait_s=0.0 if in_process else config.first_status_timeout_s)
    st = builder.AddNamedSystem("panda_lcm", hardware.diagram)
    driver = add_simulated_driver(builder, station.config, lcm, config) if in_process else None
    return st, hardware, driver, q0
