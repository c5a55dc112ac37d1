"""The paper's model: equations (3)-(8) (``dynamics``), Table 1 and the documented defaults
(``parameters``), the rest posture's linear stability (``stability``).

May import: ``core``'s top modules (``errors``, ``names``, ``arrays``) and ``core.model``. The
first floor of the core: nothing else in the core is below it.
"""
