"""``advslam batch``: every (notebook, parameters) job of a parameter file, executed with papermill as Dask
tasks, resumable; the parameter file is read and checked by :mod:`~advslam.batch.params`, the jobs run by
:mod:`~advslam.batch.runner`."""
