"""No kernel is compiled (or loaded from numba's cache) inside a control cycle: constructing the
`rti-riccati` controller and the TCP speed guard compiles every kernel their cycles call
(issue 13: first-use compilation never inside a timed loop).

The check runs in a fresh interpreter, where nothing is compiled yet: in this one, earlier
tests may have compiled every variant already, and the check could not fail."""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import numba
    import numpy as np
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource
    from pydrake.common.value import AbstractValue

    from mpic_drake.cli.bench_mpc import X_FT, standard_loop
    from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
    from mpic_drake.messages import MpSpec, MpWindow
    from mpic_drake.mpc.compiled import CompiledLinearizer
    from mpic_drake.mpc.linearize import MpcProblem
    from mpic_drake.mpc.ocp import NU, NX, MpicModel, Trajectory
    from mpic_drake.mpc.speed_guard import TcpSpeedGuard
    from mpic_drake.robot.kinematics import PandaKinematics
    from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD

    # Construction: the controller and the guard compile (or load) their kernels here.
    diagram, plant, ctrl, ref, win = standard_loop("rti-riccati")
    kin = PandaKinematics(X_FT)
    guard = TcpSpeedGuard(kin)
    lin = CompiledLinearizer(MpicModel(kin))

    compiled = []
    original = numba.core.dispatcher.Dispatcher.compile

    def recording(self, sig):
        compiled.append(self.py_func.__name__)
        return original(self, sig)

    numba.core.dispatcher.Dispatcher.compile = recording

    # Cycles: cold and warm-started ADMM solves, free motion and force control.
    sim = Simulator(diagram)
    sim.Initialize()
    sim.AdvanceTo(40 * ctrl.period)
    # A reference whose boundaries are an MpWindow's (read-only) arrays, as the tasks' are.
    window = MpWindow([0.0, 0.5, 1.0], [MpSpec("a", 0.0, 0.5),
                                         MpSpec("b", 0.5, 1.0, force_axes=[0, 0, 1, 0, 0, 0])])
    table = MpTable(p=np.zeros((2, 3)), dp=np.zeros((2, 3)),
                    quat=np.tile([1.0, 0, 0, 0], (2, 1)), omega=np.zeros((2, 3)))
    frozen = TabulatedPathReference(window.boundaries, [table, table])

    class Opaque(TabulatedPathReference):
        # Not the tables' own evaluation: sampled in Python (an entry blend, a search path).
        def evaluate(self, s):
            return super().evaluate(s)

    z = np.zeros((lin.cfg.N + 1, NX))
    z[:, :7] = Q0_ABOVE_BOARD
    for reference in (frozen, Opaque(window.boundaries, [table, table])):
        lin.linearize(MpcProblem(z[0], reference, window),
                      Trajectory(z, np.zeros((lin.cfg.N, NU))))
    # The guard's 1 kHz step with a speed bound: its kinematics.
    b = DiagramBuilder()
    g = b.AddSystem(guard)
    x = np.concatenate([Q0_ABOVE_BOARD, np.full(7, 0.1)])
    for port, value in (("desired_state", x), ("robot_state", x)):
        b.Connect(b.AddSystem(ConstantVectorSource(value)).get_output_port(),
                  g.GetInputPort(port))
    bounded = MpWindow([0.0, 1.0], [MpSpec("m", 0.0, 1.0, guard_speed_max=0.01)])
    b.Connect(b.AddSystem(ConstantValueSource(AbstractValue.Make(bounded))).get_output_port(),
              g.GetInputPort("mp_window"))
    d = b.Build()
    g.GetOutputPort("desired_state").Eval(g.GetMyContextFromRoot(d.CreateDefaultContext()))
    print("COMPILED", sorted(set(compiled)))
""")


def test_no_kernel_is_compiled_inside_a_cycle():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    line = [s for s in out.stdout.splitlines() if s.startswith("COMPILED")]
    assert line == ["COMPILED []"], out.stdout[-2000:]
