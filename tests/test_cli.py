"""The ``mpic-drake`` command line: one parser, every command listed, exit status 2 on bad input."""

from __future__ import annotations

import subprocess
import sys

from mpic_drake.cli.main import build_parser, main
from mpic_drake.mpc.backends import BACKENDS
from mpic_drake.task import skills

COMMANDS = ("demo", "teach", "train", "run", "sweep", "validate", "bench")


def test_help_lists_every_command_without_importing_drake():
    code = ("import sys\n"
            "from mpic_drake.cli.main import main\n"
            "rc = main(['--help'])\n"
            "print('pydrake loaded:', 'pydrake' in sys.modules, 'rc:', rc)\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    for command in COMMANDS:
        assert f"\n    {command} " in result.stdout, command
    assert "pydrake loaded: False rc: 0" in result.stdout


def test_bad_usage_exits_2(capsys):
    assert main([]) == 2
    assert main(["fly"]) == 2
    assert "invalid choice: 'fly'" in capsys.readouterr().err
    assert main(["demo", "peg-in-hole", "--bogus"]) == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
    assert main(["demo", "peg-in-hole", "--solver", "fast"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'fast'" in err and all(repr(b) in err for b in BACKENDS)
    assert main(["bench"]) == 2
    assert main(["train", "demo.npz"]) == 2  # --task and --out are required


def test_every_backend_is_a_solver_choice():
    parser = build_parser()
    for backend in BACKENDS:
        args = parser.parse_args(["run", "task.yaml", "--solver", backend])
        assert args.solver == backend
        args = parser.parse_args(["demo", "snap-audio", "--solver", backend])
        assert (args.name, args.solver) == ("snap-audio", backend)


def test_run_names_the_file_when_the_task_is_not_trained(tmp_path, capsys):
    assert main(["run", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    shipped = skills.task_path("snap_ethernet")
    assert main(["run", str(shipped), "--no-progress"]) == 2
    assert "names no trained DMPs" in capsys.readouterr().err


def test_commands_with_their_own_parser_get_their_arguments(capsys):
    assert main(["validate", "--help"]) == 0
    assert "usage: mpic-drake validate" in capsys.readouterr().out
    assert main(["validate", str(skills.task_path("peg_in_hole"))]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["bench", "mpc", "--help"]) == 0
    assert "usage: mpic-drake bench mpc" in capsys.readouterr().out
    assert main(["bench", "mpc", "--steps", "0"]) == 2
    assert "--steps must be >= 1" in capsys.readouterr().err


def test_ctrl_c_outside_a_run_ends_with_one_line_and_status_130(monkeypatch, capsys, tmp_path):
    import mpic_drake.teaching.session as session

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(session, "teach", interrupted)
    out = tmp_path / "demo.npz"
    assert main(["teach", "peg-in-hole", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "mpic-drake teach: interrupted (Ctrl-C)" and "Traceback" not in err
    assert not out.exists()
