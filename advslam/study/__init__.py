"""The study: one attacked run (:mod:`~advslam.study.experiment`, ``advslam attack`` / ``baseline``), the API the
notebooks call (:mod:`~advslam.study.notebook`), and the experiments past one run: the break points
(:mod:`~advslam.study.breakpoints`), white box vs transfer (:mod:`~advslam.study.whitebox`) and the offline
demo. A new experiment is a module here beside its notebook in ``notebooks/``."""
