description: >
  The study's full grid on the five TUM fr1 sequences of its Tables 1-3 (downloaded into data/ by
  `advslam batch params/paper.yaml --download`, i.e. `make reproduce`): All-frames FGSM at the five eps,
  frame-rate, time- and spatially-adaptive schedules, targeted PGD, depth and transfer, every attack
  beside the random-sign control over five seeds, the break points and the white box vs the
  transfer ladder per sequence. Hours on a CPU: use --workers or a Dask cluster.
download: [fr1_360, fr1_desk, fr1_desk2, fr1_floor, fr1_room]
defaults:
  frames: null
  features: xfeat
  resolution: native
  noise_seeds: [0, 1, 2, 3, 4]
jobs:
  - notebook: 00_quickstart
    parameters: {sequence: synthetic, frames: 300}
  - notebook: 01_perturbations
    parameters: {sequence: fr1_desk, eps_list: [0.05, 0.15]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_360
    parameters: {sequence: fr1_360, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_desk
    parameters: {sequence: fr1_desk, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_desk2
    parameters: {sequence: fr1_desk2, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_floor
    parameters: {sequence: fr1_floor, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_room
    parameters: {sequence: fr1_room, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 03_rate
    name: 03_rate_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 03_rate
    name: 03_rate_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 03_rate
    name: 03_rate_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 03_rate
    name: 03_rate_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 03_rate
    name: 03_rate_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 04_time_adaptive
    name: 04_time_adaptive_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 04_time_adaptive
    name: 04_time_adaptive_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 04_time_adaptive
    name: 04_time_adaptive_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 04_time_adaptive
    name: 04_time_adaptive_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 04_time_adaptive
    name: 04_time_adaptive_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 05_spatial
    name: 05_spatial_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 05_spatial
    name: 05_spatial_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 05_spatial
    name: 05_spatial_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 05_spatial
    name: 05_spatial_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 05_spatial
    name: 05_spatial_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 07_targeted
    name: 07_targeted_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 07_targeted
    name: 07_targeted_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 07_targeted
    name: 07_targeted_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 07_targeted
    name: 07_targeted_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 07_targeted
    name: 07_targeted_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 08_depth
    name: 08_depth_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 08_depth
    name: 08_depth_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 08_depth
    name: 08_depth_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 08_depth
    name: 08_depth_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 08_depth
    name: 08_depth_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 06_features
    parameters: {sequence: fr1_desk, frame_index: 100}
  - notebook: 09_transferability
    name: 09_transferability_fr1_360
    parameters: {sequence: fr1_360}
  - notebook: 09_transferability
    name: 09_transferability_fr1_desk
    parameters: {sequence: fr1_desk}
  - notebook: 09_transferability
    name: 09_transferability_fr1_desk2
    parameters: {sequence: fr1_desk2}
  - notebook: 09_transferability
    name: 09_transferability_fr1_floor
    parameters: {sequence: fr1_floor}
  - notebook: 09_transferability
    name: 09_transferability_fr1_room
    parameters: {sequence: fr1_room}
  - notebook: 10_breakpoints
    name: 10_breakpoints_fr1_360
    parameters: {sequence: fr1_360, frames: 60}
  - notebook: 10_breakpoints
    name: 10_breakpoints_fr1_desk
    parameters: {sequence: fr1_desk, frames: 60}
  - notebook: 10_breakpoints
    name: 10_breakpoints_fr1_desk2
    parameters: {sequence: fr1_desk2, frames: 60}
  - notebook: 10_breakpoints
    name: 10_breakpoints_fr1_floor
    parameters: {sequence: fr1_floor, frames: 60}
  - notebook: 10_breakpoints
    name: 10_breakpoints_fr1_room
    parameters: {sequence: fr1_room, frames: 60}
  - notebook: 11_whitebox_transfer
    name: 11_whitebox_transfer_fr1_360
    parameters: {sequence: fr1_360, frames: 100}
  - notebook: 11_whitebox_transfer
    name: 11_whitebox_transfer_fr1_desk
    parameters: {sequence: fr1_desk, frames: 100}
  - notebook: 11_whitebox_transfer
    name: 11_whitebox_transfer_fr1_desk2
    parameters: {sequence: fr1_desk2, frames: 100}
  - notebook: 11_whitebox_transfer
    name: 11_whitebox_transfer_fr1_floor
    parameters: {sequence: fr1_floor, frames: 100}
  - notebook: 11_whitebox_transfer
    name: 11_whitebox_transfer_fr1_room
    parameters: {sequence: fr1_room, frames: 100}
  - notebook: 12_defenses
    name: 12_defenses_fr1_360
    parameters: {sequence: fr1_360, frames: 100}
  - notebook: 13_blackbox
    name: 13_blackbox_fr1_360
    # the universal deltas learned on fr1_desk, judged on fr1_360; and the reverse below
    parameters: {sequence: fr1_360, frames: 100, start: 0, universal_train: fr1_desk}
  - notebook: 13_blackbox
    name: 13_blackbox_fr1_desk
    parameters: {sequence: fr1_desk, frames: 100, start: 0, sources: [], universal_train: fr1_360, query_targets: []}
  - notebook: 14_margin
    name: 14_margin_fr1_360
    parameters: {sequence: fr1_360, frames: 100, starts: [0, 300]}
  - notebook: 14_margin
    name: 14_margin_fr1_floor
    parameters: {sequence: fr1_floor, frames: 100, starts: [0, 300]}
