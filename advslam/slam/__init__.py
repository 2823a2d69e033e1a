"""The attacked system: CNN-feature RGB-D SLAM, split as ORB-SLAM2 is.

==========================  ===========================================================================
module                      ORB-SLAM2 counterpart
==========================  ===========================================================================
``system``                  ``System``: wires the stages; :func:`~advslam.slam.system.track` runs a sequence
``config``                  the settings file and the stages' constants (:class:`~advslam.slam.config.SlamConfig`)
``features``                ``ORBextractor``, one interface for XFeat / ALIKED / DISK / ORB (add a front end here)
``tracking``                ``Tracking``: motion model, local-map search, relocalisation, the LOST decision
``state``                   ``Tracking::mState``, with this project's LOST rules
``search``, ``matching``    ``ORBmatcher``: search by projection; brute-force descriptor matching
``pose_optimization``       ``Optimizer::PoseOptimization``
``local_mapping``           ``LocalMapping``: keyframe decision and insertion, fusion, culling, BA scheduling
``ba``                      ``Optimizer::LocalBundleAdjustment`` (GTSAM, in a worker process)
``loop``, ``loophook``      ``LoopClosing`` (place recognition, verification, correction) and its hook
``posegraph``               ``Optimizer::OptimizeEssentialGraph`` (GTSAM, Pose3: depth fixes the scale)
``vocabulary``              DBoW2's vocabulary and ``KeyFrameDatabase`` scoring
``map``                     ``Map``, ``KeyFrame``, ``MapPoint`` and the covisibility graph
``records``, ``run``        the trajectory ORB-SLAM2 saves (``SaveTrajectoryTUM``), here with per-frame records
``odometry``, ``shutter``   none: dense RGB-D refinement (profile ``full``) and rolling-shutter rectification
``profiles``                none: which stages a run uses (``full``, ``orbslam2``, ``vo``)
``feature_cache``           none: a recorded frame's features computed once, shared by every run that sees it
==========================  ===========================================================================
"""
