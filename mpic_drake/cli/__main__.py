"""``python -m mpic_drake.cli``: the same as the ``mpic-drake`` command."""

from mpic_drake.cli.main import main

raise SystemExit(main())
