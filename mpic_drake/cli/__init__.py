"""The ``mpic-drake`` command line: :mod:`~mpic_drake.cli.main` (one argparse parser) and a module
per command providing ``add_arguments(parser)`` and ``run(args)``.
"""
