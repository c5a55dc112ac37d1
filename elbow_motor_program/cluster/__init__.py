"""Work on Dask (``dask.distributed``): building program libraries (``library_build``) and
evaluating one function over many samples, resumably (``sampling``: the Monte Carlo over model
parameters); a LocalCluster by default, or an existing cluster by its scheduler address.
The file format and the look-up of libraries are in
:mod:`elbow_motor_program.core.planning.library` (numpy + h5py), so the nodes need no Dask.

May import: ``core``, dask and distributed. Never rclpy, ``recording``, ``reproduction``, ``ros``
or ``apps``.
"""
