"""What controllers receive: the joint trajectory (``trajectory``), the impedance schedule
(``impedance``) and electrical stimulation (``stimulation``).

May import: ``core``'s top modules, ``core.model``, ``core.planning``, ``core.execution`` and
``core.outputs``.
"""
