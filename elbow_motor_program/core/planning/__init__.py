"""Planning a movement: the optimal control problem of Sect. 3 (``ocp``), the request and the
planned program, velocity scaling (``scaling``), the independent verification
(``verification``), program libraries (``library``) and the one way every caller plans
(``service``).

May import: ``core``'s top modules, ``core.model`` and ``core.planning``.
"""
