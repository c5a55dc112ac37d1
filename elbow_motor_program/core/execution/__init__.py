"""A command program executed: the plant simulator and its safety envelope (``plant``) and the
closed loop of the ``~/execute`` action (``closed_loop``).

May import: ``core``'s top modules, ``core.model``, ``core.planning`` and ``core.execution``.
"""
