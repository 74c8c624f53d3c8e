"""``mpic-drake validate TASK.yaml``: check a task file and summarise it (exit 2 on error)."""

from __future__ import annotations

import sys

from mpic_drake.task.load import TaskFileError, load_task
from mpic_drake.task.summary import summarize


def validate_main(argv: list[str]) -> int:
    """``mpic-drake validate FILE.yaml``: loads a task file and prints its summary.

    Args:
        argv: the arguments after ``validate``.

    Returns:
        0 for a good file; 2 for a bad one (the error is printed to stderr) or bad usage.
    """
    if len(argv) != 1 or argv[0] in ("-h", "--help"):
        print("usage: mpic-drake validate FILE.yaml\n\nChecks a task file (skills, MPs, spans, "
              "strategies, constraints, conditions) and prints a summary.",
              file=sys.stdout if argv[:1] in (["-h"], ["--help"]) else sys.stderr)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    try:
        task = load_task(argv[0])
    except TaskFileError as e:
        print(f"mpic-drake validate: error: {e}", file=sys.stderr)
        return 2
    print(summarize(task))
    print(f"{argv[0]}: OK")
    return 0
