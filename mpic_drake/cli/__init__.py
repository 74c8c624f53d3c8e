"""The ``mpic-drake`` command line: one module per command.
"""
