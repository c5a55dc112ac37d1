"""The paper's reproduction: movement features, sweeps and parallel runners, the figures, the
claims and the report.

May import: ``core`` and ``plotting``. Never rclpy, ``recording``, ``ros`` or ``apps``.
"""
