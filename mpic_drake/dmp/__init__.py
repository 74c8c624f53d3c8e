"""Dynamic movement primitives on the path phase ``s_loc`` (paper §II-C, eqs. (4)-(6)) and
the :class:`~mpic_drake.dmp.reference.DmpReference` LeafSystem that serves them.
"""
