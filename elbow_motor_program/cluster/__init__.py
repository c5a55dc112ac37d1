"""Work on Dask: building program libraries (``dask.distributed``): a LocalCluster by default, or an
existing cluster by its scheduler address. The file format and the look-up are in
:mod:`elbow_motor_program.core.planning.library` (numpy + h5py), so the nodes need no Dask.

May import: ``core``, dask and distributed. Never rclpy, ``recording``, ``reproduction``, ``ros``
or ``apps``.
"""
