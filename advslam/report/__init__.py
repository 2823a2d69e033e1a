"""The report: the study's tables from a batch's scraps (:mod:`~advslam.report.build`), findings and their
statistics (:mod:`~advslam.report.findings`, :mod:`~advslam.report.stats`), the paper's published numbers
(:mod:`~advslam.report.paper`), figures (:mod:`~advslam.report.figures`) and the provenance check
(:mod:`~advslam.report.check`, ``advslam report --check``)."""
