"""What users run: the ``elbow-motor-program`` command line and the full-chain demo.

May import every other layer. Nothing imports ``apps``.
"""
