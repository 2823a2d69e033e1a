description: >
  The study's grid, offline, at the size one 180-minute session on 2 cores can regenerate in one batch: the shared
  real heads of TUM fr1_rpy (200 frames, fast rotation) and fr1_xyz (150 frames), every attack beside its
  controls over five seeds, on the study's system class (the `orbslam2` profile). Every notebook of the study
  runs but two, on short clips: the white box vs the transfer ladder and the black boxes on 30 and 20 frames of
  fr1_rpy from frame 100, the break points on its first 20, the margin study from frame 0, the All-frames grid
  on the first 60 frames of fr1_xyz and the schedule, targeted and depth notebooks on its first 30.
  params/paper.yaml holds the full grid (every frame, the `vo` and `full` profiles, the defenses of 12_defenses,
  the surrogate x front-end matrix of 09_transferability, ALIKED and DISK as transfer sources, the reverse
  universal delta, the margin study on both sequences): at today's cost that is more than a session (issue 29). Jobs are listed longest first, so that `--workers 2`
  keeps both cores busy to the end; `reports/README.md` (section Batch) gives the wall time and each job's
  minutes, and `advslam batch params/offline.yaml --dry-run --workers 2` the estimate for this machine (calibrate
  it on a quiet host: a loaded one prices every unit 2-3x high).
defaults:
  frames: 30
  features: xfeat
  resolution: native
  noise_seeds: [0, 1, 2, 3, 4]
jobs:
  - notebook: 11_whitebox_transfer
    # scored outside the frames the match loss was tuned on (fr1_xyz pairs), on the window 12_defenses uses too
    parameters: {sequence: fr1_rpy_head200, frames: 30, start: 100, seeds: [0, 1, 2, 3, 4], profile: orbslam2}
  - notebook: 10_breakpoints
    # PGD on xfeat costs ~3 s a frame per eps (10 steps): 20 frames x 5 seeds x <= 8 eps per search (both ends,
    # eps* to 10 %); the `vo` profile beside it only in paper.yaml
    parameters: {sequence: fr1_rpy_head200, frames: 20, seeds: [0, 1, 2, 3, 4], profiles: [orbslam2]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_xyz_head150
    # the study's five budgets on the study's system class; `full` (dense odometry) beside it in paper.yaml
    parameters: {sequence: fr1_xyz_head150, frames: 60, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3],
                 profiles: [orbslam2]}
  - notebook: 13_blackbox
    name: 13_blackbox_fr1_rpy_head200
    # ALIKED's gradient costs ~6.6 s on one core (XFeat's 0.3 s): as a transfer source it runs only in
    # paper.yaml; here XFeat's PGD-5 is judged by ALIKED and ORB (black boxes) and by XFeat (the white-box
    # reference). The white-box universal is learned on 10 frames of fr1_xyz (every 14th), 20 steps of 2 frames
    parameters: {sequence: fr1_rpy_head200, frames: 20, start: 100, steps: 5, sources: [xfeat],
                 targets: [xfeat, aliked, orb], universal_train: fr1_xyz_head150, universal_sources: [xfeat],
                 universal_targets: [xfeat, orb], universal_frames: 10, universal_stride: 14, universal_steps: 20,
                 universal_batch: 2, query_targets: [xfeat], queries: 20}
  - notebook: 14_margin
    name: 14_margin_fr1_rpy_head200
    # 8 settings x 5 seeds x (clean, FGSM, noise) from the map's first frame: SLAM runs only, the FGSM's signs
    # shared by all
    parameters: {sequence: fr1_rpy_head200, frames: 30, starts: [0]}
  - notebook: 07_targeted
    # PGD costs `steps` gradients a frame per eps and label seed: one budget, 5 steps, surrogate at 224 px
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.3], steps: 5, resolution: resize}
  - notebook: 05_spatial
    name: 05_spatial_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150}
  - notebook: 03_rate
    parameters: {sequence: fr1_xyz_head150, rates: ["1", "1/4"]}
  - notebook: 08_depth
    parameters: {sequence: fr1_xyz_head150, eps: 0.05, depth_sigmas: [2]}
  - notebook: 04_time_adaptive
    parameters: {sequence: fr1_xyz_head150}
  - notebook: 00_quickstart
    parameters: {sequence: synthetic, frames: 120}
  - notebook: 06_features
    parameters: {sequence: fr1_xyz_head150, frames: 150, frame_index: 30}
  - notebook: 01_perturbations
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.05, 0.15]}
