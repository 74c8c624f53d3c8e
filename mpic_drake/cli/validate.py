"""``mpic-drake validate TASK.yaml``: check a task file and summarise it.

Checks the skills, MPs, spans, strategies, constraints and conditions, and prints a summary.
Exit status 0 for a good file, 2 for a bad one (the error names the file, field and value).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``mpic-drake validate``."""
    parser.add_argument("file", type=Path, metavar="FILE.yaml", help="the task file")


def run(args) -> int:
    """Loads ``args.file`` and prints its summary; 2 (and the error on stderr) for a bad file."""
    from mpic_drake.task.load import TaskFileError, load_task
    from mpic_drake.task.summary import summarize

    try:
        task = load_task(args.file)
    except TaskFileError as e:
        print(f"mpic-drake validate: error: {e}", file=sys.stderr)
        return 2
    print(summarize(task))
    print(f"{args.file}: OK")
    return 0
