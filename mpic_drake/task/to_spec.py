"""A task's numbers for the MPC (docs/architecture.md §4.2, §4.4): each MP as a
world-aligned :class:`~mpic_drake.messages.MpSpec`, the task as the initial
:class:`~mpic_drake.messages.MpWindow`.

Frames. The MPC's numbers are world-aligned. A strategy may state its per-axis values (``Q_p``,
``Q_F``, ``K_e``, ``force_axes``) in the ``tool`` frame and constraints and conditions may state
wrench or position axes in it; they are mapped to world axes with the task's ``tool_axes``: the
world axis that each tool axis points along while the task runs (default ``[x, -y, -z]``: the
tool points down, so tool z = -world z, as for the Panda's tools over the board). The mapping
must be a signed permutation (:class:`AxisMap`), which maps diagonal weights and axis selections
exactly; signed quantities (thresholds) change sign with the axis. The paper's hybrid insertion
controls the force "in the end effector's z direction": the ``hybrid_force_motion`` preset is
stated in the tool frame and lands on world z. A position threshold may also be stated in the
``goal`` frame: relative to the MP's goal (the end of its reference), so that it moves with the
workpiece (:class:`~mpic_drake.task.schema.Threshold`).
"""

from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import MpSpec, MpWindow
from mpic_drake.task.presets import PRESETS
from mpic_drake.task.schema import (
    BOX_FRAMES,
    MP,
    POSITION_AXES,
    WRENCH_AXES,
    ControlStrategy,
    Task,
)


@dataclass(frozen=True)
class AxisMap:
    """A signed permutation from tool axes to world axes (see the module docstring).

    Attributes:
        perm: (3,) the world axis index each tool axis points along.
        sign: (3,) +1 or -1.
    """

    perm: tuple[int, int, int] = (0, 1, 2)
    sign: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @staticmethod
    def from_names(names) -> "AxisMap":
        """Parses e.g. ``["x", "-y", "-z"]``; raises ValueError if not a signed permutation."""
        if len(names) != 3:
            raise ValueError("needs 3 axis names")
        perm, sign = [], []
        for name in names:
            n = str(name).strip()
            s = -1.0 if n.startswith("-") else 1.0
            n = n.lstrip("+-")
            if n not in POSITION_AXES:
                raise ValueError(f"'{name}' is not one of x, y, z, -x, -y, -z")
            perm.append(POSITION_AXES.index(n))
            sign.append(s)
        if sorted(perm) != [0, 1, 2]:
            raise ValueError("each world axis must appear once")
        return AxisMap(tuple(perm), tuple(sign))

    def weights_to_world(self, v, frame: str) -> np.ndarray:
        """Maps a 6-vector of per-axis magnitudes (weights, stiffness, bounds) to world axes."""
        v = np.asarray(v, dtype=float)
        if frame == "world":
            return v.copy()
        out = np.empty(6)
        for i in range(3):
            out[self.perm[i]] = v[i]
            out[3 + self.perm[i]] = v[3 + i]
        return out

    def axis_to_world(self, axis: int, frame: str) -> tuple[int, float]:
        """World index (0..5) and sign of the component ``axis`` (0..5) of ``frame``."""
        if frame == "world":
            return axis, 1.0
        return (axis // 3) * 3 + self.perm[axis % 3], self.sign[axis % 3]


def resolve_strategy(strategy: ControlStrategy, axes: AxisMap) -> dict:
    """The strategy's numbers in world axes: the preset, then the overrides.

    Args:
        strategy: the (validated) strategy.
        axes: the task's tool-to-world map.

    Returns:
        A dict with Q_q, Q_p, Q_F, R, K_e (arrays), Q_s, Q_sdot, R_s, sdot_ref (floats) and
        force_axes ((6,) bool), world-aligned.
    """
    preset = PRESETS[strategy.preset]
    out = {}
    for name in ("Q_q", "R"):
        v = getattr(strategy, name)
        out[name] = np.array(preset[name] if v is None else v, dtype=float)
    for name in ("Q_p", "Q_F", "K_e"):
        v = getattr(strategy, name)
        out[name] = (axes.weights_to_world(preset[name], preset["frame"]) if v is None
                     else axes.weights_to_world(v, strategy.frame))
    for name in ("Q_s", "Q_sdot", "R_s", "sdot_ref"):
        v = getattr(strategy, name)
        out[name] = float(preset[name] if v is None else v)
    names, frame = ((preset["force_axes"], preset["frame"]) if strategy.force_axes is None
                    else (strategy.force_axes, strategy.frame))
    selection = np.zeros(6)
    selection[[WRENCH_AXES.index(a) for a in names]] = 1.0
    out["force_axes"] = axes.weights_to_world(selection, frame) > 0.5
    return out


def mp_to_spec(mp: MP, axes: AxisMap) -> MpSpec:
    """One MP as the MPC's :class:`MpSpec` (world-aligned weights and bounds).

    Args:
        mp: the (validated) MP.
        axes: the task's tool-to-world map.

    Returns:
        The MpSpec; constraints left out keep MpSpec's defaults.
    """
    q = resolve_strategy(mp.strategy, axes)
    c = mp.constraints
    kw = dict(name=mp.name, s_start=float(mp.span[0]), s_end=float(mp.span[1]),
              model_wrench=mp.strategy.model_wrench, **q)
    for name in ("q_min", "q_max", "qdot_d_max", "guard_axis_speed_max"):
        if getattr(c, name) is not None:
            kw[name] = np.array(getattr(c, name), dtype=float)
    for name in ("tcp_speed_max", "guard_speed_max", "sdot_min", "sdot_max", "sddot_max"):
        if getattr(c, name) is not None:
            kw[name] = float(getattr(c, name))
    if c.F_max is not None:
        kw["F_max"] = axes.weights_to_world(c.F_max, c.force_frame)
    for frame in BOX_FRAMES:
        boxes = [b for b in c.boxes if b.frame == frame]
        if boxes:
            kw[f"{frame}_lower"] = np.max([b.lower for b in boxes], axis=0).astype(float)
            kw[f"{frame}_upper"] = np.min([b.upper for b in boxes], axis=0).astype(float)
    return MpSpec(**kw)



def tool_map(task: Task) -> AxisMap:
    """The task's tool-to-world map, from its ``tool_axes``.

    Raises:
        ValueError: ``tool_axes`` is not a signed permutation of x, y, z.
    """
    return AxisMap.from_names(task.tool_axes)


def to_mp_specs(task: Task) -> list[MpSpec]:
    """The (validated) task's MPs as the MPC's numbers (world-aligned), one :class:`MpSpec` each."""
    axes = tool_map(task)
    return [mp_to_spec(mp, axes) for mp in task.mps()]


def to_window(task: Task) -> MpWindow:
    """The initial :class:`MpWindow` of the (validated) task: MP 0 active, epoch 0."""
    return MpWindow(task.boundaries(), to_mp_specs(task))
