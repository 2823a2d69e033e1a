description: >
  The study's grid, offline: the shared real heads of TUM fr1_xyz (150 frames) and fr1_rpy (200 frames) and the
  synthetic sequence, the study's five eps for All-frames, every attack beside its controls over five seeds,
  the break points, the white box vs the transfer ladder and the input defenses (12). Jobs are listed longest
  first, so that
  `--workers 2` keeps both cores busy to the end; `reports/README.md` (section Batch) gives the wall time and
  each job's minutes. The All-frames grid runs on the whole 150-frame head; the schedule, targeted and depth
  notebooks on its first 60 frames and the transfer matrix on 20 (ALIKED and DISK track at ~1 and ~0.5
  frames/s on one core), with fewer rates, depth budgets and targeted eps than params/paper.yaml: about 5.7 h
  of notebook time, i.e. ~3 h on 2 cores (measured at 1e1b8b5 with an empty run cache), of which the two
  PGD-heavy jobs (10, 11) are 100 and 118 min, side by side first, and the other eleven 64 min after them.
  Since then 02 runs two SLAM profiles, the break points are searched to 10 % from both ends, and 12 (defenses)
  and 13 (black boxes: ALIKED's gradient is ~6.6 s on one core, so its PGD runs 5 steps on 20 frames) were added:
  `advslam batch params/offline.yaml --dry-run --workers 2` gives today's estimate for this machine; calibrate it
  on a quiet host (`--calibrate`: a loaded one prices every unit 2-3x high). Measured on a quiet host on
  2026-12-21 (before 13 and channels-last XFeat): 1.5 h on 2 workers; 13 with ALIKED as a source added
  ~1.5 h of notebook time, so ALIKED's PGD runs only in paper.yaml; reports/README.md gives this file's wall time.
defaults:
  frames: 150
  features: xfeat
  resolution: native
  noise_seeds: [0, 1, 2, 3, 4]
jobs:
  - notebook: 10_breakpoints
    # PGD on xfeat costs ~3 s a frame per eps (10 steps): 20 frames x 5 seeds x <= 8 eps per search (both ends, eps* to 10 %)
    parameters: {sequence: fr1_rpy_head200, frames: 20, seeds: [0, 1, 2, 3, 4], profiles: [orbslam2, vo]}
  - notebook: 11_whitebox_transfer
    # scored outside the frames the match loss was tuned on (fr1_xyz pairs), on the window 12_defenses uses too
    parameters: {sequence: fr1_rpy_head200, frames: 30, start: 100, seeds: [0, 1, 2, 3, 4], profile: orbslam2}
  - notebook: 12_defenses
    # three defenses (a BPDA one, a squeezer, the randomised one with 4 EOT draws) beside none: two PGD-10 white
    # boxes a defense, 5 seeds
    parameters: {sequence: fr1_rpy_head200, frames: 30, start: 100, seeds: [0, 1, 2, 3, 4],
                 defenses: ["jpeg:75", "median:3", "noise:4"], eot: 4}
  - notebook: 13_blackbox
    name: 13_blackbox_fr1_rpy_head200
    # ALIKED's gradient costs ~6.6 s on one core (XFeat's 0.3 s): its PGD-5 on 20 frames x 5 seeds alone was
    # ~55 min of notebook time, so ALIKED and DISK as transfer sources, and the black-box (ALIKED) universal
    # delta, run only in paper.yaml; here XFeat's PGD is judged by ALIKED and ORB (black boxes) and by XFeat
    # (the white-box reference). The white-box universal is learned on 10 frames of fr1_xyz (every 14th),
    # 20 steps of 2 frames
    parameters: {sequence: fr1_rpy_head200, frames: 20, start: 100, steps: 5, sources: [xfeat],
                 targets: [xfeat, aliked, orb], universal_train: fr1_xyz_head150, universal_sources: [xfeat],
                 universal_targets: [xfeat, orb], universal_frames: 10, universal_stride: 14, universal_steps: 20,
                 universal_batch: 2, query_targets: [xfeat], queries: 20}
  - notebook: 13_blackbox
    name: 13_blackbox_fr1_xyz_head150
    # the reverse: learned on fr1_rpy (every 20th frame), judged on fr1_xyz, where the match loss was tuned
    parameters: {sequence: fr1_xyz_head150, frames: 30, start: 100, sources: [], universal_train: fr1_rpy_head200,
                 universal_sources: [xfeat], universal_targets: [xfeat, orb], universal_frames: 10,
                 universal_stride: 20, universal_steps: 20, universal_batch: 2, query_targets: []}
  - notebook: 14_margin
    name: 14_margin_fr1_rpy_head200
    # 8 settings x 2 starts x 5 seeds x (clean, FGSM, noise): SLAM runs only, the FGSM's signs shared by all
    parameters: {sequence: fr1_rpy_head200, frames: 30, starts: [0, 100]}
  - notebook: 14_margin
    name: 14_margin_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150, frames: 30, starts: [0, 100]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 08_depth
    parameters: {sequence: fr1_xyz_head150, frames: 60, eps: 0.05, depth_sigmas: [0.5, 2, 8]}
  - notebook: 07_targeted
    # PGD costs `steps` gradients a frame per eps and label seed: two budgets, 5 steps, surrogate at 224 px
    parameters: {sequence: fr1_xyz_head150, frames: 60, eps_list: [0.1, 0.3], steps: 5, resolution: resize}
  - notebook: 03_rate
    parameters: {sequence: fr1_xyz_head150, frames: 60, rates: ["1", "1/2", "1/4", "1/7"]}
  - notebook: 09_transferability
    parameters: {sequence: fr1_xyz_head150, frames: 20}
  - notebook: 05_spatial
    name: 05_spatial_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150, frames: 60}
  - notebook: 05_spatial
    name: 05_spatial_synthetic
    parameters: {sequence: synthetic, frames: 60}
  - notebook: 04_time_adaptive
    parameters: {sequence: fr1_xyz_head150, frames: 60}
  - notebook: 06_features
    parameters: {sequence: fr1_xyz_head150, frame_index: 30}
  - notebook: 01_perturbations
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.05, 0.15]}
  - notebook: 00_quickstart
    parameters: {sequence: synthetic, frames: 120}
